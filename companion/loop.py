"""The fixed-rate control loop: state in, SGASMC command out, every tick, whatever the phase.

Realtime: ticks on the monotonic clock at ``rate_hz`` and uses the freshest state. Lockstep:
one tick per new autopilot state (docs/lockstep.md), answered with exactly one setpoint stamped
with that state's ``time_boot_ms``. Outside the FLYING phase the loop still streams a
keep-alive (zero acceleration = hover thrust, zero yaw rate) so PX4's offboard proof of life
holds; the law and its adaptive gains only run while flying.

Each tick: own state from the autopilot, every other vehicle from the mesh, the degradation
policy's verdict (a follower that lost a dependency holds its last safe desired state with the
same law, :meth:`FormationContainmentController.hold_step`), the command, a last-line check,
the setpoint, the mesh broadcast and the flight-recorder row.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion.control.actuation import drag_compensated
from companion.control.formation_containment import (
    ControlOutput,
    FleetState,
    FormationContainmentController,
)
from companion.control.safety import SafetyFilter, SafetyInfo
from companion.control.step import ControlStep, StepResult, last_line
from companion.flight import FlightDirector, FlightPhase
from companion.health import HealthVerdict, LoopHealth, brake, health_columns, no_climb
from companion.link.px4 import OwnState, Px4Autopilot, Px4Mode
from companion.link.telemetry import Telemetry
from companion.mesh import HealthFlags, MeshNode, VehicleState
from companion.mesh.degradation import DegradationAction, DegradationDecision, DegradationPolicy
from companion.recorder import FlightRecorder, StepRecord
from companion.settings import AutopilotAction

log = logging.getLogger("companion.loop")

_ARMED, _OFFBOARD, _LANDED, _FAILSAFE = (
    int(HealthFlags[n]) for n in ("ARMED", "OFFBOARD", "LANDED", "FAILSAFE")
)
_MISSION_ACTIVE, _HOLDING, _LANDING = (
    int(HealthFlags[n]) for n in ("MISSION_ACTIVE", "HOLDING", "LANDING")
)
_LOST_LEADER, _DONE = int(HealthFlags.LOST_LEADER), int(HealthFlags.DONE)
_ENDING = (FlightPhase.LANDING, FlightPhase.AUTOPILOT, FlightPhase.DONE)
"""Phases from which landed and disarmed means the flight is over (companion/flight.py)."""


@dataclass
class LoopStep:
    """Everything one tick produced (kept as ``ControlLoop.last`` for telemetry)."""

    mission_time: float
    time_boot_ms: int
    phase: FlightPhase
    own: OwnState
    acceleration: np.ndarray
    yaw_rate: float
    output: ControlOutput | None
    ages: np.ndarray
    degradation: DegradationDecision | None
    latency_s: float
    """LOCAL_POSITION_NED off the socket -> this tick's setpoint sent, s."""
    safety: SafetyInfo | None = None
    late_s: float = 0.0
    """How late the tick started against its realtime schedule, s (0 in lockstep); more than
    one period is a deadline miss."""
    health: HealthVerdict | None = None
    """The watchdog's verdict (None: not watched, e.g. lockstep)."""


@dataclass
class LoopStats:
    ticks: int = 0
    deadline_misses: int = 0
    """Realtime ticks that started more than one period late."""
    non_finite_commands: int = 0
    """Commands the last-line check replaced by a keep-alive (should stay 0)."""
    lockstep_mesh_waits_timed_out: int = 0
    """Ticks computed before every neighbour's previous-tick state arrived."""
    safety_interventions: int = 0
    """Ticks on which the safety filter changed the command."""
    safety_fallbacks: int = 0
    """Ticks on which no command met every barrier (least-violation fallback)."""
    latencies_s: deque = field(default_factory=lambda: deque(maxlen=5000))
    """State arrival -> setpoint sent, last 5000 ticks."""
    compute_s: deque = field(default_factory=lambda: deque(maxlen=5000))
    """Time inside a tick (law + mesh + recorder), last 5000 ticks."""

    def percentiles(self, which: str = "latencies_s") -> tuple[float, float]:
        data = getattr(self, which)
        if not data:
            return float("nan"), float("nan")
        a = np.fromiter(data, float)
        return float(np.percentile(a, 50)), float(np.percentile(a, 99))


class ControlLoop:
    def __init__(
        self,
        *,
        index: int,
        n_vehicles: int,
        controller: FormationContainmentController,
        autopilot: Px4Autopilot,
        director: FlightDirector,
        rate_hz: float,
        lockstep: bool,
        mesh: MeshNode | None = None,
        policy: DegradationPolicy | None = None,
        recorder: FlightRecorder | None = None,
        safety: SafetyFilter | None = None,
        health: LoopHealth | None = None,
    ) -> None:
        self.index = index
        self.controller = controller
        self.ap = autopilot
        self.director = director
        self.dt = 1.0 / rate_hz
        self.lockstep = lockstep
        self.mesh = mesh
        self.policy = policy
        self.recorder = recorder
        self.safety = safety
        self.health = None if lockstep else health
        self.stats = LoopStats()
        self.last: LoopStep | None = None
        self._state = FleetState.zeros(n_vehicles)
        self._ages = np.full(n_vehicles, np.inf)
        self._fresh = np.zeros(n_vehicles, dtype=bool)
        self._landed = np.zeros(n_vehicles, dtype=bool)
        self._cooperative = np.zeros(n_vehicles, dtype=bool)
        self.pipeline = ControlStep(controller, safety, check=True)
        self.pipeline.warm_up(n_vehicles, self.dt)
        self._limits = controller.section.limits
        self._drag = controller.section.drag_per_s
        self._last_desired: np.ndarray | None = None
        self._degradation_landing = False
        self._hold_ceiling: float | None = None

    async def run(self) -> None:
        last_ms = -1
        next_tick = time.monotonic()
        while True:
            late = 0.0
            if self.lockstep:
                # No answer before setup is done: the bridge's clock waits meanwhile, so every
                # parameter and stream request lands before the first tick, in every run.
                await self.director.setup_done.wait()
                own = await self.ap.next_state(last_ms, timeout=5.0)
                if own is None:
                    continue
            else:
                next_tick += self.dt
                own, late, locked = await await_tick(self.ap, next_tick, self.dt, last_ms)
                if late > self.dt:
                    self.stats.deadline_misses += 1
                    next_tick = time.monotonic()
                elif locked:
                    next_tick = time.monotonic()  # follow the stream's phase
                if own is None:
                    continue
            last_ms = own.time_boot_ms
            await self._tick(own, late)
            self.director.pacer.ticked(own.time_boot_ms / 1000.0)

    def log_lockstep_waits(self) -> None:
        """At exit in lockstep: N > 0 ticks computed before a neighbour's previous state was
        in, so this run may differ from another with the same seed (docs/lockstep.md)."""
        if self.lockstep:
            waits = self.stats.lockstep_mesh_waits_timed_out
            how = log.warning if waits else log.info
            how("lockstep mesh waits timed out: %d", waits)

    async def _tick(self, own: OwnState, late_s: float = 0.0) -> None:
        started = time.monotonic()
        t = self.director.mission_time()
        phase = self.director.phase
        self._gather(own)
        stage = self.director.stage()
        if self.mesh is not None and t is not None and self.lockstep and stage is None:
            if not await self.mesh.wait_for(t - self.dt, timeout=0.05):
                self.stats.lockstep_mesh_waits_timed_out += 1
            self._gather(own)

        output, decision, safety = None, None, None
        acceleration, yaw_rate, command = np.zeros(3), 0.0, np.zeros(4)  # the keep-alive
        verdict = self._watch(own, late_s, started, phase)
        healthy = verdict is None or verdict.healthy
        if phase is FlightPhase.FLYING and t is not None and healthy:
            decision = self._degradation(t, own)
            acceleration, yaw_rate, command, result = self._fly(t, own, decision)
            output, safety = result.output, result.safety
        elif not healthy:
            # no law, only damp the own velocity until PX4 Hold takes over
            brake_acc, _, _ = last_line(brake(own.velocity)[None, :], np.zeros(1), self._limits)
            acceleration = brake_acc[0]
            command[:3] = acceleration
        self._state.acceleration[self.index] = command
        # The mesh first: in lockstep the bridge steps once every setpoint is in, so each
        # neighbour's state of this tick is then already queued at every receiver, and their
        # wait for it no longer races a sender preempted between its two sends.
        self._broadcast(t, own, stage, phase, decision, healthy, command)
        self.ap.send_acceleration(acceleration, yaw_rate, own.time_boot_ms)
        latency = time.monotonic() - own.received_monotonic
        step = LoopStep(
            t if t is not None else float("nan"),
            own.time_boot_ms,
            phase,
            own,
            acceleration,
            yaw_rate,
            output,
            self._ages.copy(),
            decision,
            latency,
            safety,
            late_s,
            verdict,
        )
        self.last = step
        self.stats.ticks += 1
        self.stats.latencies_s.append(latency)
        if self.recorder is not None:
            self._record(step)
        self.stats.compute_s.append(time.monotonic() - started)

    def _fly(self, t: float, own: OwnState, decision):
        """The law's step for this vehicle -> (setpoint, yaw rate, broadcast command, result)."""
        result = self._step(t, own, decision)
        acceleration, yaw_rate = result.acceleration[0], float(result.yaw_rate[0])
        if result.safety is not None and result.safety.infeasible[0]:
            # No command met every barrier: the fallback may push away, never climb away.
            acceleration = no_climb(acceleration, own.velocity)
        command = result.command[0].copy()  # what was sent: feed-forward, safety model
        command[:3] = acceleration
        self._count(result)
        if any(self._drag):  # PX4 is asked for the acceleration plus the airframe's drag
            acceleration = drag_compensated(acceleration, own.velocity, self._drag, self._limits)
        return acceleration, yaw_rate, command, result

    def _broadcast(self, t, own: OwnState, stage, phase, decision, healthy, command) -> None:
        """The own state to the mesh: a start announcement before t = 0 (``start = "fleet"``),
        then the state and the command sent, every tick."""
        if self.mesh is not None and stage is not None:  # start = "fleet", before t = 0
            flags = health_flags(self.ap.telemetry, phase, decision) | stage[0]
            state = VehicleState(
                stage[1], own.position, own.velocity, own.yaw, own.yaw_rate, flags=flags
            )
            self.mesh.announce(state, own.time_boot_ms / 1000.0)
        elif self.mesh is not None and t is not None:
            self.mesh.send(
                VehicleState(
                    t,
                    own.position,
                    own.velocity,
                    own.yaw,
                    own.yaw_rate,
                    tuple(command),
                    health_flags(self.ap.telemetry, phase, decision, healthy),
                )
            )

    def _gather(self, own: OwnState) -> None:
        """Fleet state: neighbours from the mesh, own row from the autopilot."""
        s, i = self._state, self.index
        if self.mesh is not None:
            t = self.director.mission_time()
            until = t - 0.5 * self.dt if (self.lockstep and t is not None) else None
            snap = self.mesh.snapshot(until=until)
            f = snap.fleet
            s.position[:], s.velocity[:] = f.position, f.velocity
            s.yaw[:], s.yaw_rate[:] = f.yaw, f.yaw_rate
            own_command = s.acceleration[i].copy()
            s.acceleration[:] = f.acceleration
            s.acceleration[i] = own_command
            self._ages[:] = snap.ages
            self._fresh[:] = snap.fresh
            for k, flags in enumerate(snap.flags):
                bits = int(flags)  # plain-int bit tests: IntFlag's & builds a new member
                self._landed[k] = bool(bits & _LANDED) and not bits & _ARMED
                self._cooperative[k] = bool(bits & _MISSION_ACTIVE)
        s.position[i], s.velocity[i] = own.position, own.velocity
        s.yaw[i], s.yaw_rate[i] = own.yaw, own.yaw_rate
        self._ages[i], self._fresh[i] = 0.0, True

    def _watch(
        self, own: OwnState, late_s: float, now: float, phase: FlightPhase
    ) -> HealthVerdict | None:
        """Feed the watchdog; while it says unhealthy, ask the director for PX4 Hold."""
        if self.health is None:
            return None
        others = np.delete(np.where(self._landed, np.inf, self._ages), self.index)
        compute = self.stats.compute_s[-1] if self.stats.compute_s else 0.0
        verdict = self.health.observe(
            now, late_s, compute, own.time_boot_ms / 1000.0, own.received_monotonic, others
        )
        if verdict.changed:
            how = log.info if verdict.healthy else log.warning
            how(
                "loop %s (%s): own state %.0f ms old, freshest neighbour %.0f ms, gap %.0f ms, "
                "%.0f %% ticks overran",
                "healthy again" if verdict.healthy else "unhealthy",
                verdict.fault.value if verdict.fault else "clear",
                1e3 * verdict.own_age_s,
                1e3 * verdict.neighbour_age_s,
                1e3 * verdict.gap_s,
                100 * verdict.overrun_fraction,
            )
        if verdict.healthy:
            self.director.request_health_resume()
        elif phase is FlightPhase.FLYING:
            self.director.request_health_hold(verdict.fault.value if verdict.fault else "")
        return verdict

    def _brake(self, own: OwnState) -> np.ndarray:
        """Unhealthy: no law, only damp the own velocity (never a push up beyond stopping a
        descent) until PX4 Hold takes over; PX4 ignores it once out of OFFBOARD."""
        return brake(own.velocity)

    def _degradation(self, t: float, own: OwnState) -> DegradationDecision | None:
        """The policy's verdict (followers on a mesh); a LAND verdict is requested once."""
        if self.policy is None:
            return None
        xi = (*own.position, own.yaw)
        decision = self.policy.update(t, self._fresh, desired=self._last_desired, own=xi)
        if decision is not None and decision.action is not DegradationAction.NOMINAL:
            ceiling = self._hold_ceiling
            if ceiling is None:  # a degraded hold never climbs above where it began
                ceiling = self._hold_ceiling = float(own.position[2])
            target = decision.hold_target
            target = (*own.position, own.yaw) if target is None else target
            decision = dataclasses.replace(
                decision, hold_target=(*target[:2], min(float(target[2]), ceiling), target[3])
            )
        else:
            self._hold_ceiling = None
        if decision.action is DegradationAction.LAND and not self._degradation_landing:
            self._degradation_landing = True
            self.director.request(AutopilotAction.LAND)
        return decision

    def _step(self, t: float, own: OwnState, decision: DegradationDecision | None) -> StepResult:
        """The shared pipeline (control/step.py) on the gathered state; own row is last sent."""
        if decision is None or decision.action is DegradationAction.NOMINAL:
            decoupled = () if decision is None else decision.decoupled
            output = self.pipeline.law(t, self._state, self.dt, decoupled=decoupled)
            self._last_desired = output.desired[0].copy()
        else:
            target = decision.hold_target
            if target is None:
                target = (*own.position, own.yaw)
            output = self.pipeline.law(t, self._state, self.dt, hold=np.array(target)[None, :])
        landed = self._landed.copy()
        landed[self.index] = False
        return self.pipeline.command(
            t, output, self._state, self._ages, landed=landed, cooperative=self._cooperative
        )

    def _count(self, result: StepResult) -> None:
        self.stats.non_finite_commands += int(result.replaced[0])
        if result.safety is not None:
            self.stats.safety_interventions += int(result.safety.intervened[0])
            self.stats.safety_fallbacks += int(result.safety.infeasible[0])

    def _record(self, step: LoopStep) -> None:
        own = step.own
        degradation = "" if step.degradation is None else step.degradation.action.value
        loop_ms, late_ms = 1e3 * step.latency_s, 1e3 * step.late_s
        info = step.safety
        extra = (
            (0, 0.0, 0)
            if info is None
            else (int(info.intervened[0]), float(info.correction[0]), int(info.infeasible[0]))
        ) + health_columns(step.health)
        head = (step.mission_time, step.phase.value, own.position, own.velocity, own.yaw)
        tail = {
            "ages": step.ages,
            "degradation": degradation,
            "loop_ms": loop_ms,
            "late_ms": late_ms,
            "state_boot_ms": own.time_boot_ms,
            "extra": extra,
        }
        if step.output is None:
            row = StepRecord(*head, own.yaw_rate, **tail)
        else:
            # what was sent: the safety filter's command, not the law's
            sent = (*step.acceleration, step.output.command[0][3])
            row = StepRecord.from_output(*head, own.yaw_rate, step.output, command=sent, **tail)
        self.recorder.record(row)


async def await_tick(
    ap, due: float, dt: float, last_ms: int
) -> tuple[OwnState | None, float, bool]:
    """Real time: the tick starts when a new state arrives within half a period of ``due``
    (``time.monotonic()``), else at the window's end on the last state (its age tells the
    watchdog). Locking onto the autopilot's stream keeps state -> setpoint to the compute time,
    as in lockstep, instead of up to a period more with a free-running timer at another phase.
    ``ap``: anything with ``next_state(after_ms, timeout)`` and ``state``.
    Returns (state, how late the tick started, whether it locked onto a new state)."""
    opens, closes = due - 0.5 * dt, due + 0.5 * dt
    delay = opens - time.monotonic()
    if delay > 0:
        await asyncio.sleep(delay)
    remaining = closes - time.monotonic()
    own = None
    if remaining > 0:
        own = await ap.next_state(last_ms, timeout=remaining)
    now = time.monotonic()
    if own is not None:
        return own, max(0.0, now - max(opens, own.received_monotonic)), True
    return ap.state, max(0.0, now - closes), False


def health_flags(
    t: Telemetry, phase: FlightPhase, decision: DegradationDecision | None, healthy: bool = True
) -> HealthFlags:
    """The mode and health bits this vehicle broadcasts, from its autopilot's telemetry."""
    bits = 0  # plain ints: each IntFlag | builds a new member
    if t.armed:
        bits |= _ARMED
    if t.mode is Px4Mode.OFFBOARD:
        bits |= _OFFBOARD
    if t.landed:
        bits |= _LANDED
    if t.system_status == 5:  # MAV_STATE_CRITICAL: a failsafe is active
        bits |= _FAILSAFE
    if phase is FlightPhase.FLYING and healthy:
        bits |= _MISSION_ACTIVE
    if phase is FlightPhase.HOLDING or not healthy:
        bits |= _HOLDING
    if phase is FlightPhase.LANDING:
        bits |= _LANDING
    if phase in _ENDING and t.landed and not t.armed:  # the director's condition for DONE
        bits |= _DONE
    if decision is not None and decision.action is not DegradationAction.NOMINAL:
        bits |= _LOST_LEADER
    return HealthFlags(bits)
