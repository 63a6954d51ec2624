"""The per-vehicle flight sequence: preflight, start, offboard + arm, mission, land.

The director decides *what* the vehicle should be doing (its :class:`FlightPhase`); the control
loop (:mod:`companion.loop`) runs every tick whatever the phase and reads it to decide whether
the law flies or a keep-alive setpoint is sent. Autopilot modes are always confirmed from the
heartbeat (PX4 acks DO_SET_MODE before it decides).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from companion.clock import FleetClock, MissionClock, Pacer
from companion.fleet_start import FleetStart, StartSequence
from companion.flight_phase import FlightError, FlightPhase, FrameMismatch, TakeoverRefused
from companion.link.px4 import Px4Autopilot, Px4Mode
from companion.mesh.packet import HealthFlags
from companion.preflight import Preflight
from companion.settings import AutopilotAction, LinkSettings, StartRule
from companion.start import to_wire

log = logging.getLogger("companion.flight")

__all__ = [
    "FleetStart",
    "FlightDirector",
    "FlightError",
    "FlightPhase",
    "FrameMismatch",
    "TakeoverRefused",
]

PX4_MODE_OF = {
    AutopilotAction.HOLD: Px4Mode.HOLD,
    AutopilotAction.LAND: Px4Mode.LAND,
    AutopilotAction.RETURN: Px4Mode.RTL,
    AutopilotAction.POSITION: Px4Mode.POSCTL,
}


Reply = Callable[[bool, "str | None"], None]
"""An operator request's verdict: ``reply(ok, error)``, called once (the bus acks with it)."""


def _no_reply(ok: bool, error: str | None) -> None:
    del ok, error


_BEFORE_FLIGHT = frozenset({"connecting", "preflight", "waiting_start", "arming"})


class FlightDirector(Preflight, StartSequence):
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
                await self.pacer.pause()  # one more tick broadcasts DONE: no one waits for us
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
