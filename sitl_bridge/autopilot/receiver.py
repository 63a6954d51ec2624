"""PX4's MAVLink receiver for one vehicle: addressing rules and who handles what.

A message addressed to another system (or to another component of this one) is dropped
silently and counted, so a command for sysid 2 never gets an ack from sysid 1. Commands go to the
link layer (stream control, capabilities, home) or to the commander (arming, modes); anything
else gets UNSUPPORTED. Mission, parameter and FTP traffic get PX4's answers. The setpoints PX4
flies but this emulator does not (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_GLOBAL_INT,
MANUAL_CONTROL) are counted (``setpoint_unsupported.KIND``) and refused with one STATUSTEXT per
kind, never silently. Handlers run one at a time, in arrival order, inside the bridge's step.

The receiver only decodes: :func:`route` turns a message into a typed intent (the way PX4's
modules exchange uORB topics), and the vehicle acts on it. It never calls back into the vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot import ftp

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Link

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


def addressed_to_us(sysid: int, target_system: int, target_component: int) -> bool:
    return target_system == sysid and target_component in (0, 1)


def command_for_us(sysid: int, msg) -> bool:
    if msg.command in _ANY_TARGET_COMMANDS:
        return msg.target_system in (0, sysid)
    return addressed_to_us(sysid, msg.target_system, msg.target_component)


def ack(link: Link, cmd: Command, result: int) -> None:
    link.send(
        mavlink.MAVLink_command_ack_message(
            cmd.command, result, 0, 0, cmd.source_system, cmd.source_component
        )
    )


@dataclass(frozen=True)
class Counted:
    """Nothing to do but count (``rx_ignored``: no handler; ``rx_foreign``: not for us)."""

    counter: str


@dataclass(frozen=True)
class Reply:
    """Answer on the link it came from at once (PING, FTP); ``counter`` counted first if set."""

    message: Any
    counter: str | None = None


@dataclass(frozen=True)
class CommandIntent:
    """A COMMAND_LONG/INT for this vehicle: the commander decides, the ack follows."""

    command: Command


@dataclass(frozen=True)
class Handle:
    """A message for one of the vehicle's services, by ``kind``: ``setpoint``, ``param``,
    ``timesync``, ``heartbeat``, ``signing``, ``mission``."""

    kind: str
    msg: Any


@dataclass(frozen=True)
class Unflown:
    """A setpoint PX4 flies but this emulator does not: counted, refused with one STATUSTEXT."""

    kind: str
    """The message name."""
    text: str
    """Why, for the STATUSTEXT."""


Intent = Counted | Reply | CommandIntent | Handle | Unflown
FOREIGN = Counted("rx_foreign")


def route(sysid: int, msg) -> Intent | None:
    """What vehicle ``sysid`` is to do with one decoded message (None: nothing)."""
    handler = _HANDLERS.get(msg.get_type())
    if handler is None:
        return Counted("rx_ignored")
    return handler(sysid, msg)


def _on_command(sysid: int, msg) -> Intent | None:
    if not command_for_us(sysid, msg):
        return FOREIGN
    return CommandIntent(command_from(msg))


def _addressed(kind: str):
    def on(sysid: int, msg) -> Intent:
        if not addressed_to_us(sysid, msg.target_system, msg.target_component):
            return FOREIGN
        return Handle(kind, msg)

    return on


def _unaddressed(kind: str):
    return lambda sysid, msg: Handle(kind, msg)


def _on_ping(sysid: int, msg) -> Intent | None:
    if msg.target_system == 0 and msg.target_component == 0:
        hdr = msg.get_header()
        return Reply(
            mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, hdr.srcSystem, hdr.srcComponent)
        )
    return None


def _on_ftp(sysid: int, msg) -> Intent:
    if not ftp.addressed(sysid, msg):
        return FOREIGN
    hdr = msg.get_header()
    return Reply(ftp.reply(msg, hdr.srcSystem, hdr.srcComponent), "ftp_requests")


_UNFLOWN = {
    "SET_ATTITUDE_TARGET": "attitude/thrust offboard is not emulated",
    "SET_POSITION_TARGET_GLOBAL_INT": "global offboard setpoints are not emulated",
    "MANUAL_CONTROL": "no manual control input is emulated",
}


def _on_unflown(sysid: int, msg) -> Intent:
    kind = msg.get_type()
    target = (msg.target, 1) if kind == "MANUAL_CONTROL" else (
        msg.target_system, msg.target_component,
    )  # fmt: skip
    if not addressed_to_us(sysid, *target):
        return FOREIGN
    return Unflown(kind, _UNFLOWN[kind])


_MISSION_KINDS = (
    "MISSION_REQUEST_LIST", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_COUNT",
    "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
)  # fmt: skip

_HANDLERS = {
    "COMMAND_LONG": _on_command,
    "COMMAND_INT": _on_command,
    "SET_POSITION_TARGET_LOCAL_NED": _addressed("setpoint"),
    "PARAM_REQUEST_LIST": _addressed("param"),
    "PARAM_REQUEST_READ": _addressed("param"),
    "PARAM_SET": _addressed("param"),
    "TIMESYNC": _unaddressed("timesync"),
    "PING": _on_ping,
    "HEARTBEAT": _unaddressed("heartbeat"),
    "SETUP_SIGNING": _addressed("signing"),
    "FILE_TRANSFER_PROTOCOL": _on_ftp,
    **{kind: _unaddressed("mission") for kind in _MISSION_KINDS},  # its own addressing rule
    **{kind: _on_unflown for kind in _UNFLOWN},
}
