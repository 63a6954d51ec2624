"""The per-vehicle flight sequence: preflight, start, offboard + arm, mission, land.

The director decides *what* the vehicle should be doing (its :class:`FlightPhase`); the control
loop (:mod:`companion.loop`) runs every tick whatever the phase and reads it to decide whether
the law flies or a keep-alive setpoint is sent. Autopilot modes are always confirmed from the
heartbeat (PX4 acks DO_SET_MODE before it decides).
"""

from __future__ import annotations

import asyncio
import logging
import time
from enum import StrEnum

from pymavlink.dialects.v20 import common as mavlink

from companion.clock import MissionClock, Pacer
from companion.link.px4 import Px4Autopilot, Px4Mode
from companion.link.url import LinkError
from companion.settings import COM_OBL_RC_ACT, AutopilotAction, LinkSettings, StartRule

log = logging.getLogger("companion.flight")

PX4_MODE_OF = {
    AutopilotAction.HOLD: Px4Mode.HOLD,
    AutopilotAction.LAND: Px4Mode.LAND,
    AutopilotAction.RETURN: Px4Mode.RTL,
    AutopilotAction.POSITION: Px4Mode.POSCTL,
}


class FlightPhase(StrEnum):
    CONNECTING = "connecting"
    PREFLIGHT = "preflight"
    WAITING_START = "waiting_start"
    ARMING = "arming"
    FLYING = "flying"
    HOLDING = "holding"
    LANDING = "landing"
    AUTOPILOT = "autopilot"
    """The autopilot left OFFBOARD on its own (failsafe, RC): the companion stops commanding."""
    DONE = "done"


class FlightError(RuntimeError):
    """The sequence cannot go on (one line, for the operator)."""


class TakeoverRefused(FlightError):
    """The autopilot is already armed: a (re)started companion must not restart a mission."""


class FlightDirector:
    """Runs the sequence against one PX4; ``phase`` is read by the control loop every tick."""

    def __init__(
        self,
        autopilot: Px4Autopilot,
        settings: LinkSettings,
        clock: MissionClock,
        duration_s: float,
        control_rate_hz: float,
        pacer: Pacer | None = None,
    ) -> None:
        self.ap = autopilot
        self.pacer = pacer or autopilot.pacer
        autopilot.pacer = self.pacer
        self.settings = settings
        self.clock = clock
        self.duration_s = duration_s
        self.control_rate_hz = control_rate_hz
        self.phase = FlightPhase.CONNECTING
        self.events: asyncio.Queue[str] = asyncio.Queue()
        self._start_request = asyncio.Event()
        self._operator: asyncio.Queue[AutopilotAction | str] = asyncio.Queue()
        self.health_hold: str | None = None
        """Why the loop's watchdog has the vehicle in PX4 Hold (None: it has not)."""
        self._health_wanted: str | None = None
        self.setup_done = asyncio.Event()
        """Streams and parameters are set: the control loop may start answering lockstep ticks
        (until then the bridge's clock waits, so setup lands on the same tick in every run)."""

    def _enter(self, phase: FlightPhase, why: str = "") -> None:
        if phase is not self.phase:
            log.info("phase %s -> %s%s", self.phase, phase, f" ({why})" if why else "")
            self.phase = phase
            self.events.put_nowait(f"{phase.value}{': ' + why if why else ''}")

    def mission_time(self) -> float | None:
        s = self.ap.state
        return None if s is None else self.clock.mission_time(s.time_boot_ms, s.received_monotonic)

    # -- operator requests (MQTT, signals) ------------------------------------------------

    def request_start(self, at_unix: float | None = None) -> None:
        if at_unix is not None and self.settings.start is StartRule.COMMAND:
            self.clock.start_at_unix = at_unix
        self._start_request.set()

    def request_health_hold(self, why: str) -> None:
        """The loop's watchdog (companion/health.py): the law cannot be flown, hold here."""
        self._health_wanted = why

    def request_health_resume(self) -> None:
        """The watchdog is satisfied again: a hold it caused may end."""
        self._health_wanted = None

    def request(self, action: AutopilotAction | str) -> None:
        """``hold`` / ``land`` from the operator or a shutdown; ``resume`` after a hold."""
        self._operator.put_nowait(action)

    # -- the sequence ---------------------------------------------------------------------

    async def run(self) -> FlightPhase:
        await self.ap.wait_heartbeat(self.settings.heartbeat_timeout_s)
        self._enter(FlightPhase.PREFLIGHT)
        await self._preflight()
        self._enter(FlightPhase.WAITING_START)
        await self._wait_for_start()
        self._enter(FlightPhase.ARMING)
        await self._offboard_and_arm()
        await self._until(lambda: (self.mission_time() or -1.0) >= 0.0)
        started = self.mission_time() or 0.0
        if started > 0.1:
            log.warning(
                "armed %.2f s after mission time 0: raise [link] arm_lead_s (now %g s)",
                started,
                self.settings.arm_lead_s,
            )
        self._enter(FlightPhase.FLYING, f"mission time {started:.2f}")
        return await self._fly()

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
        action = COM_OBL_RC_ACT[self.settings.offboard_loss_action]
        # Before take-off nothing is urgent: give a busy autopilot (or a loaded SITL host) more
        # time to echo than a command ack gets.
        echoed = await self.ap.set_param("COM_OBL_RC_ACT", action, timeout=1.0, retries=5)
        if echoed != action:
            raise FlightError(
                f"autopilot did not take COM_OBL_RC_ACT = {action} "
                f"(read back {echoed}); refusing to fly with an unknown "
                "offboard-loss action"
            )
        if self.settings.offboard_loss_timeout_s is not None:
            echoed = await self.ap.set_param(
                "COM_OF_LOSS_T", self.settings.offboard_loss_timeout_s, timeout=1.0, retries=5
            )
            if echoed is None or abs(echoed - self.settings.offboard_loss_timeout_s) > 1e-3:
                raise FlightError(f"autopilot did not take COM_OF_LOSS_T (read back {echoed})")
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
                await self.ap.command(
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                    retries=1,
                )
            await self.pacer.pause()

    def _healthy(self) -> bool:
        status = self.ap.telemetry.sys_status
        if status is None:
            return False
        needed = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return bool(status.onboard_control_sensors_health & needed) or not (
            status.onboard_control_sensors_present & needed
        )

    async def _wait_for_start(self) -> None:
        rule = self.settings.start
        lead = self.settings.arm_lead_s
        if rule is StartRule.AUTOPILOT_CLOCK:
            self.clock.start_at_autopilot_s = self.settings.start_at_s
        elif rule is StartRule.IMMEDIATE and self.pacer.lockstep:
            self.clock.start_at_autopilot_s = self.pacer.now() + lead
        elif rule is StartRule.IMMEDIATE:
            self.clock.start_at_monotonic = time.monotonic() + lead
        else:
            await self._start_request.wait()
            if self.clock.start_at_unix is None:
                self.clock.start_at_monotonic = time.monotonic() + lead
        await self._until(lambda: (self.mission_time() or -1e9) >= -lead)

    async def _offboard_and_arm(self) -> None:
        # The control loop has been streaming keep-alive setpoints since the first tick, so
        # PX4's offboard proof of life holds and OFFBOARD may be selected before arming.
        if not await self.ap.set_mode(Px4Mode.OFFBOARD):
            raise FlightError(f"autopilot refused OFFBOARD (mode {self.ap.telemetry.mode.name})")
        if not await self.ap.arm():
            texts = "; ".join(self.ap.status_texts[-2:])
            raise FlightError(f"autopilot refused to arm{': ' + texts if texts else ''}")

    async def _fly(self) -> FlightPhase:
        while True:
            t = self.mission_time() or 0.0
            mode = self.ap.telemetry.mode
            if self.phase is FlightPhase.FLYING:
                if t >= self.duration_s:
                    if not self.settings.land_at_end:
                        await self._hand_over(AutopilotAction.HOLD, "mission complete")
                        self._enter(FlightPhase.DONE, "holding at mission end")
                        return self.phase
                    await self._hand_over(AutopilotAction.LAND, "mission complete")
                elif mode is not Px4Mode.OFFBOARD and await self._left_offboard():
                    self._enter(FlightPhase.AUTOPILOT, f"autopilot switched to {mode.name}")
            if (
                self.phase in (FlightPhase.LANDING, FlightPhase.AUTOPILOT)
                and not self.ap.telemetry.armed
                and self.ap.telemetry.landed
            ):
                self._enter(FlightPhase.DONE, "landed and disarmed")
                return self.phase
            try:
                action = self._operator.get_nowait()
            except asyncio.QueueEmpty:
                action = None
            if action is not None:
                self.health_hold = None  # the operator's word replaces the watchdog's
                await self._operator_action(action)
            await self._health_step(t)
            await self.pacer.pause()

    async def _health_step(self, t: float) -> None:
        """Hold while the watchdog asks; fly on once it is satisfied; land at mission end."""
        wanted = self._health_wanted
        # On the ground the loop's brake keeps it there (Hold would let PX4 auto-disarm).
        if wanted is not None and self.phase is FlightPhase.FLYING and not self.ap.telemetry.landed:
            self.health_hold = wanted
            await self._hand_over(AutopilotAction.HOLD, f"loop unhealthy: {wanted}")
        if self.health_hold is None or self.phase is not FlightPhase.HOLDING:
            return
        if t >= self.duration_s:
            self.health_hold = None
            if self.settings.land_at_end:
                await self._hand_over(AutopilotAction.LAND, "mission complete")
            return
        if wanted is None and await self.ap.set_mode(Px4Mode.OFFBOARD):
            self.health_hold = None
            self._enter(FlightPhase.FLYING, "loop healthy again")

    async def _left_offboard(self) -> bool:
        """True if the autopilot stays out of OFFBOARD for a moment (not a heartbeat glitch)."""
        deadline = self.pacer.deadline(0.3)
        while not self.pacer.expired(deadline):
            await self.pacer.pause()
        return self.ap.telemetry.mode is not Px4Mode.OFFBOARD

    async def _operator_action(self, action) -> None:
        if action == "resume":
            if self.phase is FlightPhase.HOLDING and await self.ap.set_mode(Px4Mode.OFFBOARD):
                self._enter(FlightPhase.FLYING, "resumed by operator")
            return
        if isinstance(action, AutopilotAction):
            await self._hand_over(action, "operator")

    async def _hand_over(self, action: AutopilotAction, why: str) -> None:
        mode = PX4_MODE_OF[action]
        ok = await self.ap.set_mode(mode)
        if not ok:
            log.error("autopilot refused %s", mode.name)
        phase = FlightPhase.LANDING if action is AutopilotAction.LAND else FlightPhase.HOLDING
        self._enter(phase, why)

    async def shutdown(self) -> None:
        """On SIGINT/SIGTERM: give the vehicle to the configured autopilot mode if airborne."""
        if self.ap.telemetry.armed and self.phase not in (FlightPhase.DONE,):
            await self._hand_over(self.settings.on_shutdown, "shutdown")

    async def _until(self, predicate) -> None:
        while not predicate():
            await self.pacer.pause()
