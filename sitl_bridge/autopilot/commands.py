"""The commands an emulated PX4 answers, one handler each, and the table the receiver uses.

Link-layer commands (REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, capabilities, home) answer from
the vehicle's streams and telemetry; the rest go to the commander. Each handler returns the
:class:`~sitl_bridge.autopilot.commander.Outcome` the ack carries. NaN or out-of-range
parameters are DENIED and counted (``command_invalid``), never acted on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from sitl_bridge.autopilot import offboard, telemetry
from sitl_bridge.autopilot.commander import FORCE_MAGIC, Outcome
from sitl_bridge.autopilot.modes import NavState, nav_state_for
from sitl_bridge.autopilot.receiver import Command

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Link
    from sitl_bridge.autopilot.view import AutopilotView


def _invalid(v: AutopilotView, why: str) -> Outcome:
    v.counters.inc("command_invalid")
    return Outcome(mavlink.MAV_RESULT_DENIED, why)


def _request_message(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    p1 = cmd.params[0]
    name = telemetry.BY_ID.get(int(p1)) if math.isfinite(p1) else None
    if name is None:
        return Outcome(mavlink.MAV_RESULT_DENIED)
    msg = telemetry.BUILDERS[name](v, v.last_snapshot, v.slot)
    if msg is None:  # PX4: the stream had nothing to send (WIND_COV without an estimate)
        return Outcome(mavlink.MAV_RESULT_DENIED)
    link.send(msg)
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _set_message_interval(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    msg_id, interval = cmd.params[0], cmd.params[1]
    if not (math.isfinite(msg_id) and math.isfinite(interval)) or interval < -1:
        return _invalid(v, "SET_MESSAGE_INTERVAL: bad parameters")
    name = telemetry.BY_ID.get(int(msg_id))
    schedule = v.schedules[id(link)]
    if name is None or not schedule.set_interval(name, int(interval), v.now_us):
        return Outcome(mavlink.MAV_RESULT_FAILED)
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _get_message_interval(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    p1 = cmd.params[0]
    if not math.isfinite(p1):
        return _invalid(v, "GET_MESSAGE_INTERVAL: bad message id")
    name = telemetry.BY_ID.get(int(p1))
    interval = v.schedules[id(link)].interval_us(name) if name else 0
    link.send(mavlink.MAVLink_message_interval_message(int(p1), interval))
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _capabilities(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    link.send(telemetry.autopilot_version(v, v.last_snapshot, v.slot))
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _get_home(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    link.send(telemetry.home_position(v, v.last_snapshot, v.slot))
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _set_home(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    p = cmd.params
    if p[0] == 1.0:
        v.home_enu = np.array(v.plant.position[v.slot])
        return Outcome(mavlink.MAV_RESULT_ACCEPTED)
    if not all(math.isfinite(x) for x in p[4:7]) or abs(p[4]) > 90 or abs(p[5]) > 180:
        return _invalid(v, "DO_SET_HOME: bad position")
    home = frames.geodetic_to_enu(v.geodetic, [p[4], p[5], p[6]])
    if np.abs(home).max() > offboard.MAX_POSITION_M:
        return _invalid(v, "DO_SET_HOME: too far from the local origin")
    v.home_enu = home
    return Outcome(mavlink.MAV_RESULT_ACCEPTED)


def _arm_disarm(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    p1, p2 = cmd.params[0], cmd.params[1]
    force = p2 == FORCE_MAGIC
    landed = bool(v.plant.landed[v.slot])
    if p1 == 1.0:
        return v.commander.arm(v.now, landed, v.offboard_valid(), force)
    if p1 == 0.0:
        return v.commander.disarm(v.now, landed, force)
    return _invalid(v, "ARM_DISARM: param1 must be 0 or 1")


def _set_mode(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
    if not (math.isfinite(p1) and math.isfinite(p2)):
        return _invalid(v, "DO_SET_MODE: bad parameters")
    if not int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Outcome(mavlink.MAV_RESULT_DENIED, "DO_SET_MODE: only custom modes are supported")
    sub = int(p3) if math.isfinite(p3) else 0
    mode = nav_state_for(int(p2), sub)
    if mode is None:
        return Outcome(mavlink.MAV_RESULT_DENIED, f"unknown mode {int(p2)}/{sub}")
    if mode is NavState.LAND and v.refuse_land():
        return _LAND_REFUSED
    return v.commander.request_mode(mode, v.offboard_valid())


def _takeoff(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    alt_amsl = cmd.params[6]
    if math.isfinite(alt_amsl):
        rel = alt_amsl - (v.geodetic.alt_m + v.home_enu[2])
        if not 0.0 < rel <= v.params.spec("MIS_TAKEOFF_ALT").maximum:
            return _invalid(v, f"Takeoff denied: altitude {rel:.1f} m above home out of range")
        v.takeoff_request = rel
    return v.commander.request_mode(NavState.TAKEOFF, v.offboard_valid())


_LAND_REFUSED = Outcome(
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Switching to Land is currently not available"
)


def _land(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    if v.refuse_land():
        return _LAND_REFUSED
    return v.commander.request_mode(NavState.LAND, v.offboard_valid())


def _return(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    return v.commander.request_mode(NavState.RTL, v.offboard_valid())


def _reposition(v: AutopilotView, cmd: Command, link: Link) -> Outcome:
    lat, lon, alt = cmd.params[4], cmd.params[5], cmd.params[6]
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        return _invalid(v, "DO_REPOSITION: bad position")
    here = np.array(v.plant.position[v.slot])
    target = frames.geodetic_to_enu(v.geodetic, [lat, lon, alt if math.isfinite(alt) else 0.0])
    if not math.isfinite(alt):
        target[2] = here[2]
    if np.abs(target).max() > offboard.MAX_POSITION_M:
        return _invalid(v, "DO_REPOSITION: too far from the local origin")
    if not v.commander.armed or v.plant.landed[v.slot]:
        return Outcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Reposition denied: not flying")
    v.hold_target = target
    return v.commander.request_mode(NavState.HOLD, v.offboard_valid())


COMMANDS: dict[int, Callable[[AutopilotView, Command, Link], Outcome]] = {
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: _get_home,
    mavlink.MAV_CMD_DO_SET_HOME: _set_home,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
}
