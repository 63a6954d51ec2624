"""PX4's MAVLink receiver for one vehicle: addressing rules and who handles what.

A message addressed to another system (or to another component of this one) is dropped
silently and counted, so a command for sysid 2 never gets an ack from sysid 1. Commands go to the
link layer (stream control, capabilities, home) or to the commander (arming, modes); anything
else gets UNSUPPORTED. Mission, parameter and FTP traffic get PX4's answers. The setpoints PX4
flies but this emulator does not (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_GLOBAL_INT,
MANUAL_CONTROL) are counted (``setpoint_unsupported.KIND``) and refused with one STATUSTEXT per
kind, never silently. Handlers run one at a time, in arrival order, inside the bridge's step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot import ftp

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Address, Link
    from sitl_bridge.autopilot.vehicle import EmulatedPx4

_GLOBAL_INT_FRAMES = frozenset({0, 5, 6, 10, 11})  # COMMAND_INT frames whose x/y are lat/lon e7
_ANY_TARGET_COMMANDS = frozenset(
    {mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION}
)


@dataclass(frozen=True)
class Command:
    """COMMAND_LONG or COMMAND_INT, normalised: params 5-6 in degrees for global frames."""

    command: int
    """MAV_CMD."""
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7 (NaN = unset, as MAVSDK sends)."""
    source_system: int
    """Sender's sysid (the ack's target_system)."""
    source_component: int
    """Sender's compid (the ack's target_component)."""


def command_from(msg) -> Command:
    hdr = msg.get_header()
    if msg.get_type() == "COMMAND_INT":
        if msg.frame in _GLOBAL_INT_FRAMES:
            x, y = msg.x / 1e7, msg.y / 1e7
        else:
            x, y = float(msg.x), float(msg.y)
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
    else:
        params = (
            msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7
        )  # fmt: skip
    return Command(msg.command, tuple(float(p) for p in params), hdr.srcSystem, hdr.srcComponent)


def addressed_to_us(v: EmulatedPx4, target_system: int, target_component: int) -> bool:
    return target_system == v.sysid and target_component in (0, 1)


def command_for_us(v: EmulatedPx4, msg) -> bool:
    if msg.command in _ANY_TARGET_COMMANDS:
        return msg.target_system in (0, v.sysid)
    return addressed_to_us(v, msg.target_system, msg.target_component)


def ack(link: Link, cmd: Command, result: int) -> None:
    link.send(
        mavlink.MAVLink_command_ack_message(
            cmd.command, result, 0, 0, cmd.source_system, cmd.source_component
        )
    )


def dispatch(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    """Route one decoded message of vehicle ``v``."""
    kind = msg.get_type()
    handler = _HANDLERS.get(kind)
    if handler is None:
        v.counters.inc("rx_ignored")
        return
    handler(v, msg, link, addr)


def _on_command(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not command_for_us(v, msg):
        v.counters.inc("rx_foreign")
        return
    cmd = command_from(msg)
    v.counters.inc("commands")
    v.handle_command(cmd, link)


def _on_setpoint(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not addressed_to_us(v, msg.target_system, msg.target_component):
        v.counters.inc("rx_foreign")
        return
    v.handle_setpoint(msg)


def _on_param(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not addressed_to_us(v, msg.target_system, msg.target_component):
        v.counters.inc("rx_foreign")
        return
    v.params_service.handle(msg, link)


def _on_timesync(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    reply = v.timesync_reply(msg)
    if reply is not None:
        link.send(reply)


def _on_ping(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if msg.target_system == 0 and msg.target_component == 0:
        hdr = msg.get_header()
        link.send(
            mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, hdr.srcSystem, hdr.srcComponent)
        )


def _on_heartbeat(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    v.heard_heartbeat(msg, link, addr)


def _on_setup_signing(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not addressed_to_us(v, msg.target_system, msg.target_component):
        v.counters.inc("rx_foreign")
        return
    v.handle_setup_signing(msg, bool(getattr(msg, "_signed", False)))


def _on_mission(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not v.mission_service.addressed(msg):
        v.counters.inc("rx_foreign")
        return
    v.mission_service.handle(msg, link, v.now)


def _on_ftp(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    if not ftp.addressed(v.sysid, msg):
        v.counters.inc("rx_foreign")
        return
    v.counters.inc("ftp_requests")
    hdr = msg.get_header()
    link.send(ftp.reply(msg, hdr.srcSystem, hdr.srcComponent))


_UNFLOWN = {
    "SET_ATTITUDE_TARGET": "attitude/thrust offboard is not emulated",
    "SET_POSITION_TARGET_GLOBAL_INT": "global offboard setpoints are not emulated",
    "MANUAL_CONTROL": "no manual control input is emulated",
}


def _on_unflown(v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
    kind = msg.get_type()
    target = (msg.target, 1) if kind == "MANUAL_CONTROL" else (
        msg.target_system, msg.target_component,
    )  # fmt: skip
    if not addressed_to_us(v, *target):
        v.counters.inc("rx_foreign")
        return
    counter = f"setpoint_unsupported.{kind.lower()}"
    first = v.counters[counter] == 0
    v.counters.inc(counter)
    if first:
        hint = "use SET_POSITION_TARGET_LOCAL_NED"
        v.statustext(mavlink.MAV_SEVERITY_WARNING, f"{kind} ignored: {_UNFLOWN[kind]}; {hint}")


_MISSION_KINDS = (
    "MISSION_REQUEST_LIST", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_COUNT",
    "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
)  # fmt: skip

_HANDLERS = {
    "COMMAND_LONG": _on_command,
    "COMMAND_INT": _on_command,
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
    "PARAM_REQUEST_LIST": _on_param,
    "PARAM_REQUEST_READ": _on_param,
    "PARAM_SET": _on_param,
    "TIMESYNC": _on_timesync,
    "PING": _on_ping,
    "HEARTBEAT": _on_heartbeat,
    "SETUP_SIGNING": _on_setup_signing,
    "FILE_TRANSFER_PROTOCOL": _on_ftp,
    **{kind: _on_mission for kind in _MISSION_KINDS},
    **{kind: _on_unflown for kind in _UNFLOWN},
}
