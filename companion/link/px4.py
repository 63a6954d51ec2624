"""PX4 on the other end of the link: the generic MAVLink vehicle plus what is PX4's own.

PX4's own: its main/sub custom modes (:class:`Px4Mode`), confirmed from the HEARTBEAT, never the
COMMAND_ACK alone (PX4 acks DO_SET_MODE twice); INT32 parameters sent byte-wise in the float
field. Everything else (telemetry, commands, acks, parameter reads) is :mod:`.vehicle`'s.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.link.connection import MavlinkConnection
from companion.link.constants import ACCELERATION_YAW_RATE_MASK
from companion.link.handshake import Backoff
from companion.link.telemetry import OwnState, Px4Mode, Telemetry, yaw_rate_from_attitude
from companion.link.vehicle import MavlinkVehicle

__all__ = [
    "ACCELERATION_YAW_RATE_MASK",
    "OwnState",
    "Px4Autopilot",
    "Px4Mode",
    "Telemetry",
    "yaw_rate_from_attitude",
]


UNUSED_ONBOARD_STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_ODOMETRY,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_PING,
)
"""Streams PX4's onboard link sends by default that the companion never reads (px4-facts):
about 230 of its ~340 messages a second. Each costs a Python parse (the largest share of a
companion's CPU), so preflight turns them off with SET_MESSAGE_INTERVAL -1."""


class Px4Autopilot(MavlinkVehicle):
    """Talks to one PX4 over a :class:`MavlinkConnection`; run :meth:`receive` as a task."""

    unused_streams = UNUSED_ONBOARD_STREAMS

    def __init__(
        self,
        link: MavlinkConnection,
        target_system: int,
        fleet_origin: frames.GeodeticOrigin | None = None,
        local_frame: frames.LocalFrame | None = None,
    ) -> None:
        super().__init__(link, target_system, fleet_origin, local_frame)
        self.mode_requests = 0  # DO_SET_MODEs the last set_mode sent (1: confirmed at once)

    async def set_mode(self, mode: Px4Mode, deadline_s: float | None = None) -> bool:
        """Ask for a mode until the HEARTBEAT shows it (the ack alone proves nothing), re-asking
        with a growing wait until ``deadline_s`` (default ``backoff.deadline_s``): a loaded PX4
        confirms seconds late, and a refusal (a mode not available yet) may clear."""
        main, sub = mode.value
        deadline = self.pacer.deadline(deadline_s or self.backoff.deadline_s)
        self.mode_requests = 0
        for wait in self.backoff.waits():
            if self.telemetry.mode is mode:
                return True
            if self.pacer.expired(deadline):
                return False
            self.mode_requests += 1
            await self.command(
                mavlink.MAV_CMD_DO_SET_MODE,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                main,
                sub,
                retries=1,
            )
            if await self._wait_for(lambda: self.telemetry.mode is mode, wait, deadline):
                return True
        raise AssertionError  # waits() never ends

    async def set_param(
        self, name: str, value: float | int, backoff: Backoff | None = None
    ) -> float | int | None:
        """PARAM_SET (INT32 byte-wise as PX4 expects), re-sent until PX4 echoes the value or
        the deadline; returns the last value echoed (None if PX4 never answered)."""
        if isinstance(value, int):
            ptype = mavlink.MAV_PARAM_TYPE_INT32
            encoded = struct.unpack("<f", struct.pack("<i", value))[0]
        else:
            ptype, encoded = mavlink.MAV_PARAM_TYPE_REAL32, float(value)

        msg = self.link.codec.param_set_encode(
            self.target_system, self.target_component, name.encode(), encoded, ptype
        )
        return await self._param_exchange(name, msg, value, backoff or self.param_backoff)
