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
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.clock import FleetClock, MissionClock, Pacer
from companion.link.handshake import same_value
from companion.link.px4 import Px4Autopilot, Px4Mode
from companion.link.url import LinkError
from companion.mesh.packet import HealthFlags
from companion.settings import COM_OBL_RC_ACT, AutopilotAction, LinkSettings, StartRule
from companion.start import agreed_us, missing, to_wire

log = logging.getLogger("companion.flight")

PX4_MODE_OF = {
    AutopilotAction.HOLD: Px4Mode.HOLD,
    AutopilotAction.LAND: Px4Mode.LAND,
    AutopilotAction.RETURN: Px4Mode.RTL,
    AutopilotAction.POSITION: Px4Mode.POSCTL,
}


@dataclass(frozen=True)
class FleetStart:
    """Who takes part in ``start = "fleet"`` and where their announcements are read."""

    index: int = 0
    """This vehicle's index in the fleet file."""
    ids: tuple[str, ...] = ("",)
    """Every vehicle's id, fleet order."""
    stages: Callable[[], list[tuple[int | None, int | None]]] = lambda: [(None, None)]
    """Per vehicle (READY, PRIMED) fleet µs heard (MeshNode.stage_times)."""

    @property
    def others(self) -> list[str]:
        return [vid for k, vid in enumerate(self.ids) if k != self.index]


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


Reply = Callable[[bool, "str | None"], None]
"""An operator request's verdict: ``reply(ok, error)``, called once (the bus acks with it)."""


def _no_reply(ok: bool, error: str | None) -> None:
    del ok, error


_BEFORE_FLIGHT = frozenset({"connecting", "preflight", "waiting_start", "arming"})


class FlightError(RuntimeError):
    """The sequence cannot go on (one line, for the operator)."""


class FrameMismatch(FlightError):
    """The autopilot's home disagrees with the fleet file beyond the tolerance."""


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
        expected_home: tuple[float, float, float] | None = None,
        fleet: FleetStart | None = None,
    ) -> None:
        """``expected_home``: the vehicle's world ENU start on the ground (its ``initial``),
        checked against the autopilot's HOME_POSITION; None skips the check. ``fleet``: who
        else must be ready under ``start = "fleet"`` (None: this vehicle alone)."""
        self.expected_home = expected_home
        self.fleet = fleet or FleetStart()
        self.fleet_clock = FleetClock(clock.lockstep)
        self.ready_us: int | None = None
        self.primed_us: int | None = None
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
        self._pending: tuple[AutopilotAction | str, Reply] | None = None
        """The one operator request waiting for the flight loop (newest wins: no backlog)."""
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
        """None also once the autopilot's clock restarted: no mission is flown on that clock."""
        s = self.ap.state
        if s is None or self.ap.rebooted:
            return None
        return self.clock.mission_time(s.time_boot_ms, s.received_monotonic)

    def mesh_time(self) -> float | None:
        """The mesh's clock: mission time, but None while start announcements go out (their
        stamps are fleet times, and peers are not expected to send states yet)."""
        return None if self.stage() is not None else self.mission_time()

    def stage(self) -> tuple[HealthFlags, float] | None:
        """``start = "fleet"``, before mission time 0: the announcement to broadcast."""
        if self.settings.start is not StartRule.FLEET or self.ready_us is None:
            return None
        if self.primed_us is None:
            return HealthFlags.READY, to_wire(self.ready_us)
        t = self.mission_time()
        if t is not None and t >= 0.0:
            return None
        return HealthFlags.PRIMED, to_wire(self.primed_us)

    # -- operator requests (MQTT, signals) ------------------------------------------------

    def request_start(self, at_unix: float | None = None, reply: Reply = _no_reply) -> None:
        """Start the mission (before flight) or resume it after a hold (see :meth:`request`)."""
        if self.phase.value not in _BEFORE_FLIGHT:
            self.request("start", reply)
            return
        if at_unix is not None and self.settings.start is StartRule.COMMAND:
            self.clock.start_at_unix = at_unix
        self._start_request.set()
        reply(True, None)

    def request(self, action: AutopilotAction | str, reply: Reply = _no_reply) -> None:
        """``hold`` / ``land`` / ``start`` (= ``resume``) in flight, from the operator or the
        degradation policy. Refused at once when the phase forbids it (a completed mission is
        never resumed); otherwise it replaces the request still waiting, whose reply says it
        was superseded, so a flood of commands leaves one request, never a backlog. A waiting
        ``land`` is never replaced by anything but a ``land``."""
        refusal = self._refusal(action)
        if refusal is None and self._pending is not None:
            waiting, waiting_reply = self._pending
            if waiting is AutopilotAction.LAND and action is not AutopilotAction.LAND:
                refusal = "refused: a land is waiting to be carried out"
            else:
                waiting_reply(False, f"superseded by a newer {_name(action)}")
        if refusal is not None:
            reply(False, refusal)
            return
        self._pending = (action, reply)

    @property
    def operator_pending(self) -> str | None:
        """The operator request waiting for the flight loop (``start``/``hold``/``land``)."""
        return None if self._pending is None else _name(self._pending[0])

    def _refusal(self, action: AutopilotAction | str) -> str | None:
        """Why ``action`` cannot be carried out now (None: it can)."""
        phase, name = self.phase, _name(action)
        if phase is FlightPhase.DONE:
            return f"{name} refused: the flight is over"
        if phase is FlightPhase.AUTOPILOT:
            return f"{name} refused: the autopilot has the vehicle ({self.ap.telemetry.mode.name})"
        if name == "start":
            if phase is FlightPhase.LANDING:
                return "start refused: the vehicle is landing"
            if (self.mission_time() or -1.0) >= self.duration_s:
                return "start refused: the mission is complete"
            return None
        if phase.value in _BEFORE_FLIGHT:
            return f"{name} refused: not flying yet ({phase.value})"
        if phase is FlightPhase.LANDING and action is not AutopilotAction.LAND:
            return f"{name} refused: the vehicle is landing"
        return None

    def request_health_hold(self, why: str) -> None:
        """The loop's watchdog (companion/health.py): the law cannot be flown, hold here."""
        self._health_wanted = why

    def request_health_resume(self) -> None:
        """The watchdog is satisfied again: a hold it caused may end."""
        self._health_wanted = None

    # -- the sequence ---------------------------------------------------------------------

    async def run(self) -> FlightPhase:
        await self.ap.wait_heartbeat(self.settings.heartbeat_timeout_s)
        self._enter(FlightPhase.PREFLIGHT)
        await self._preflight()
        self._enter(FlightPhase.WAITING_START)
        await self._wait_for_start()
        self._enter(FlightPhase.ARMING)
        await self._offboard_and_arm()
        await self._request_home()
        await self._until(lambda: (self.mission_time() or -1.0) >= 0.0)
        self.ap.freeze_local_frame()
        started = self.mission_time() or 0.0
        if started > 0.1:
            log.warning(
                "armed %.2f s after mission time 0: raise [link] arm_lead_s (now %g s)",
                started,
                self.settings.arm_lead_s,
            )
        self._enter(FlightPhase.FLYING, f"mission time {started:.2f}")
        try:
            return await self._fly()
        finally:
            if self._pending is not None:
                self._pending[1](False, "refused: the flight is over")
                self._pending = None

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

    async def _wait_for_start(self) -> None:
        rule = self.settings.start
        lead = self.settings.arm_lead_s
        if rule is StartRule.FLEET:
            await self._fleet_start()
            return
        if rule is StartRule.AUTOPILOT_CLOCK:
            # Mission time follows the autopilot's own clock, in real time too: in SITL that is
            # the simulator's clock, which may run slower than the wall clock on a loaded host
            # (a wall-clock mapping then ran the mission ahead of the physics: tracking RMS
            # 0.6 m at a bridge real-time factor of 0.88). States arrive drained, so their
            # stamps are not late; fleets of independent autopilots use start = "fleet".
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

    async def _fleet_start(self) -> None:
        """OFFBOARD, READY; arm once the whole fleet is ready; PRIMED; mission time 0 at the
        latest arming plus ``start_lead_s`` (companion/start.py)."""
        s = self.settings
        if not await self.ap.set_mode(Px4Mode.OFFBOARD):
            raise FlightError(f"autopilot refused OFFBOARD (mode {self.ap.telemetry.mode.name})")
        self.ready_us = await self._fleet_now_us()
        log.info("ready: waiting for %s", ", ".join(self.fleet.others) or "nobody")
        arm_at = await self._agreed(0, s.arm_settle_s, "READY")
        await self._until(lambda: self._now_us() >= arm_at or self._someone_primed())
        self._enter(FlightPhase.ARMING)
        if not await self.ap.arm():
            texts = "; ".join(self.ap.status_texts[-2:])
            raise FlightError(f"autopilot refused to arm{': ' + texts if texts else ''}")
        self.primed_us = self._now_us()
        start_us = await self._agreed(1, s.start_lead_s, "PRIMED")
        if self.pacer.lockstep:
            self.clock.start_at_autopilot_s = self.fleet_clock.boot_s(start_us)
        else:
            self.clock.start_at_unix = start_us / 1e6
        log.info(
            "fleet start agreed: mission time 0 at fleet time %.6f (%.2f s from now)",
            start_us / 1e6,
            (start_us - self._now_us()) / 1e6,
        )

    async def _fleet_now_us(self) -> int:
        """Fleet time now, once it is known (lockstep: after the first SYSTEM_TIME)."""
        deadline = self.pacer.deadline(self.settings.health_timeout_s)
        while not self.fleet_clock.ready:
            self.fleet_clock.learn(self.ap.telemetry.system_time)
            if self.fleet_clock.ready:
                break
            if self.pacer.expired(deadline):
                raise LinkError(f"{self.ap.link.url}: no SYSTEM_TIME from the autopilot")
            await self.pacer.pause()
        return self._now_us()

    def _now_us(self) -> int:
        state = self.ap.state
        return self.fleet_clock.now_us(0 if state is None else state.time_boot_ms)

    def _someone_primed(self) -> bool:
        return any(primed is not None for _, primed in self.fleet.stages())

    async def _agreed(self, column: int, lead_s: float, what: str) -> int:
        """Wait until every vehicle's ``what`` time is known; the agreed instant (fleet µs)."""
        deadline = self.pacer.deadline(self.settings.fleet_ready_timeout_s)
        while True:
            rows = self.fleet.stages()
            own = self.ready_us if column == 0 else self.primed_us
            times = [own if k == self.fleet.index else row[column] for k, row in enumerate(rows)]
            if column == 0:  # PRIMED implies READY: a vehicle already armed was ready
                times = [
                    t if t is not None or row[1] is None else row[1]
                    for t, row in zip(times, rows, strict=True)
                ]
            agreed = agreed_us(times, lead_s)
            if agreed is not None:
                return agreed
            if self.pacer.expired(deadline):
                raise FlightError(
                    f"fleet not {what} within {self.settings.fleet_ready_timeout_s:g} s: "
                    f"not heard from {', '.join(missing(times, self.fleet.ids))}"
                )
            await self.pacer.pause()

    async def _offboard_and_arm(self) -> None:
        if self.ap.telemetry.armed and self.ap.telemetry.mode is Px4Mode.OFFBOARD:
            return  # start = "fleet" armed before agreeing the start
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
                if self.ap.rebooted:  # Hold, not keep-alives: PX4 may still be in OFFBOARD
                    held = await self.ap.set_mode(Px4Mode.HOLD)
                    why = "handed to Hold" if held else "Hold refused"
                    self._enter(
                        FlightPhase.AUTOPILOT, f"autopilot rebooted: mission stopped, {why}"
                    )
                elif t >= self.duration_s:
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
            if self._pending is not None:
                (action, reply), self._pending = self._pending, None
                self.health_hold = None  # the operator's word replaces the watchdog's
                await self._operator_action(action, reply)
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

    async def _operator_action(self, action: AutopilotAction | str, reply: Reply) -> None:
        refusal = self._refusal(action)  # again: the phase may have changed while it waited
        if refusal is not None:
            reply(False, refusal)
            return
        if _name(action) == "start":
            if self.phase is not FlightPhase.HOLDING:
                reply(True, None)  # flying already
            elif await self.ap.set_mode(Px4Mode.OFFBOARD):
                self._enter(FlightPhase.FLYING, "resumed by operator")
                reply(True, None)
            else:
                reply(False, f"autopilot refused OFFBOARD (mode {self.ap.telemetry.mode.name})")
            return
        wanted = FlightPhase.LANDING if action is AutopilotAction.LAND else FlightPhase.HOLDING
        if self.phase is not wanted:
            await self._hand_over(action, "operator")
        mode = PX4_MODE_OF[action]
        ok = self.ap.telemetry.mode is mode
        reply(ok, None if ok else f"autopilot refused {mode.name}")

    async def _hand_over(self, action: AutopilotAction, why: str) -> None:
        """Give the vehicle to PX4's mode, asking again until its HEARTBEAT shows it: until
        then the phase (and the control loop) stays as it is, so a refused LAND never leaves
        a vehicle uncommanded. Stops asking once the vehicle is down and disarmed."""
        mode = PX4_MODE_OF[action]
        refusals = 0
        while not await self.ap.set_mode(mode):
            t = self.ap.telemetry
            if not t.armed and t.landed:
                break
            refusals += 1
            log.error(
                "autopilot refused %s for %g s (mode %s, %d time%s): asking again",
                mode.name,
                self.settings.handshake_deadline_s,
                t.mode.name,
                refusals,
                "" if refusals == 1 else "s",
            )
        if self.ap.mode_requests > 1 or refusals:
            log.warning(
                "autopilot took %s after %d requests (%s)",
                mode.name,
                self.ap.mode_requests + refusals,
                "; ".join(self.ap.status_texts[-1:]) or "no reason given",
            )
        phase = FlightPhase.LANDING if action is AutopilotAction.LAND else FlightPhase.HOLDING
        self._enter(phase, why)

    async def shutdown(self) -> None:
        """On SIGINT/SIGTERM: give the vehicle to the configured autopilot mode if airborne."""
        if self.ap.telemetry.armed and self.phase not in (FlightPhase.DONE,):
            await self._hand_over(self.settings.on_shutdown, "shutdown")

    async def _until(self, predicate) -> None:
        while not predicate():
            if self.ap.rebooted:
                raise FlightError("autopilot rebooted before take-off: not starting the mission")
            await self.pacer.pause()


def _name(action: AutopilotAction | str) -> str:
    """``start`` for both ``start`` and ``resume``; the action's value otherwise."""
    text = action.value if isinstance(action, AutopilotAction) else str(action)
    return "start" if text == "resume" else text
