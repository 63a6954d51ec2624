"""The preflight half of the flight director: streams, failsafe parameters, health, home.

A mixin of :class:`companion.flight.FlightDirector` (moved here as is, to keep each module
short); it uses the director's ``ap``, ``settings``, ``pacer``, ``control_rate_hz``,
``expected_home`` and ``setup_done``.
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.flight_phase import FlightError, FrameMismatch, TakeoverRefused
from companion.link.handshake import same_value
from companion.link.url import LinkError
from companion.settings import COM_OBL_RC_ACT

log = logging.getLogger("companion.flight")


class Preflight:
    """Before the start: refuse a vehicle already flying, set up, wait until healthy."""

    async def _preflight(self) -> None:
        if self.ap.telemetry.armed:
            raise TakeoverRefused(
                f"autopilot is armed in {self.ap.telemetry.mode.name}: not taking over a vehicle "
                "already flying (its own failsafe keeps it); restart once it has landed"
            )
        rate = self.settings.stream_rate_hz or self.control_rate_hz
        for msg_id, hz in (
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, rate),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
            (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
            (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 1.0),
        ):
            result = await self.ap.request_interval(msg_id, hz)
            if result not in (None, mavlink.MAV_RESULT_ACCEPTED):
                log.warning("stream %d at %g Hz refused (result %s)", msg_id, hz, result)
        for msg_id in self.ap.unused_streams:  # parsing them was most of a companion's CPU
            result = await self.ap.request_interval(msg_id, 0.0)
            if result not in (None, mavlink.MAV_RESULT_ACCEPTED):
                log.debug("turning stream %d off refused (result %s)", msg_id, result)
        await self._write_param(
            "COM_OBL_RC_ACT", COM_OBL_RC_ACT[self.settings.offboard_loss_action]
        )
        if self.settings.offboard_loss_timeout_s is not None:
            await self._write_param("COM_OF_LOSS_T", float(self.settings.offboard_loss_timeout_s))
        self.setup_done.set()
        deadline = self.pacer.deadline(self.settings.health_timeout_s)
        while self.ap.state is None or not self._healthy():
            if self.pacer.expired(deadline):
                if self.ap.local_frame is None:
                    missing = "GPS_GLOBAL_ORIGIN (where its local frame sits)"
                else:
                    missing = "local position" if self.ap.state is None else "pre-arm health"
                raise LinkError(
                    f"{self.ap.link.url}: no {missing} from the autopilot within "
                    f"{self.settings.health_timeout_s:g} s"
                )
            if self.ap.local_frame is None:
                missing = (
                    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
                    if self.ap.telemetry.gps_origin is None
                    else mavlink.MAVLINK_MSG_ID_HOME_POSITION
                )
                await self.ap.command(mavlink.MAV_CMD_REQUEST_MESSAGE, missing, retries=1)
            await self.pacer.pause()
        self._check_home()

    async def _request_home(self) -> None:
        """PX4 sets its home again at arming; ask for it now rather than wait for its 0.5 Hz
        stream, so heights start from the take-off point (a refusal is only logged)."""
        if self.ap.local_frame is None or self.expected_home is None:
            return
        result = await self.ap.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION, retries=1
        )
        if result not in (None, mavlink.MAV_RESULT_ACCEPTED):
            log.warning("HOME_POSITION request refused (result %s)", result)

    def _check_home(self) -> None:
        """Refuse to fly when the autopilot's home is not where the fleet file puts the vehicle
        (beyond ``[link] frame_*_tolerance_m``): a wrong origin or a swapped vehicle."""
        home = self.ap.telemetry.home
        if self.expected_home is None or home is None:
            return
        lla = (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
        horizontal, vertical = frames.home_mismatch(self.ap.fleet_origin, lla, self.expected_home)
        s = self.settings
        if horizontal > s.frame_horizontal_tolerance_m or vertical > s.frame_vertical_tolerance_m:
            raise FrameMismatch(
                f"autopilot home is {horizontal:.2f} m across and {vertical:.2f} m up/down from "
                f"where the fleet file puts this vehicle (tolerance "
                f"{s.frame_horizontal_tolerance_m:g} m / {s.frame_vertical_tolerance_m:g} m, "
                "[link] frame_*_tolerance_m): check [fleet.origin] and the vehicle's initial"
            )
        log.info("autopilot home within %.2f m across, %.2f m up/down", horizontal, vertical)

    async def _write_param(self, name: str, value: float | int) -> None:
        """Write, and if no echo matched within the deadline, read back before giving up: a
        loaded PX4 drops echoes, and flying with an unknown failsafe is not an option."""
        echoed = await self.ap.set_param(name, value)
        if echoed is not None and same_value(echoed, value):
            return
        read = await self.ap.get_param(name)
        if read is not None and same_value(read, value):
            log.info("%s = %s confirmed by read-back (echo %s)", name, value, echoed)
            return
        raise FlightError(
            f"autopilot did not take {name} = {value} within "
            f"{self.settings.param_deadline_s:g} s (echo {echoed}, read back {read}); "
            "refusing to fly with an unknown offboard-loss failsafe"
        )

    def _healthy(self) -> bool:
        status = self.ap.telemetry.sys_status
        if status is None:
            return False
        needed = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return bool(status.onboard_control_sensors_health & needed) or not (
            status.onboard_control_sensors_present & needed
        )
