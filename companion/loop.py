"""The fixed-rate control loop: state in, SGASMC command out, every tick, whatever the phase.

Realtime: ticks on the monotonic clock at ``rate_hz`` and uses the freshest state. Lockstep:
one tick per new autopilot state (docs/lockstep.md), answered with exactly one setpoint stamped
with that state's ``time_boot_ms``. Outside the FLYING phase the loop still streams a
keep-alive (zero acceleration = hover thrust, zero yaw rate) so PX4's offboard proof of life
holds; the law and its adaptive gains only run while flying.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from companion.control.formation_containment import (
    ControlOutput,
    FleetState,
    FormationContainmentController,
)
from companion.flight import FlightDirector, FlightPhase
from companion.link.px4 import OwnState, Px4Autopilot


class Neighbours(Protocol):
    """What the loop needs from the mesh (an adapter over :mod:`companion.mesh`)."""

    def fill(self, state: FleetState, ages: np.ndarray, now: float) -> None:
        """Write every other vehicle's latest state into ``state`` (NaN where never heard)."""
        ...

    def publish(
        self, mission_time: float, own: OwnState, command: np.ndarray, flags: int
    ) -> None: ...

    async def wait_for(self, mission_time: float, timeout: float) -> None: ...


class StepSink(Protocol):
    """The flight recorder (and anything else that wants every step)."""

    def write(self, step: LoopStep) -> None: ...


@dataclass
class LoopStep:
    """Everything one tick produced, for the recorder and the operator bus."""

    mission_time: float
    time_boot_ms: int
    phase: FlightPhase
    own: OwnState
    acceleration: np.ndarray
    yaw_rate: float
    output: ControlOutput | None
    ages: np.ndarray
    latency_s: float


@dataclass
class LoopStats:
    ticks: int = 0
    deadline_misses: int = 0
    """Realtime ticks that started more than one period late."""
    non_finite_commands: int = 0
    """Commands the last-line check replaced by a keep-alive (should stay 0)."""
    latencies_s: deque = field(default_factory=lambda: deque(maxlen=5000))
    """State arrival -> setpoint sent, last 5000 ticks."""

    def latency_percentiles(self) -> tuple[float, float]:
        if not self.latencies_s:
            return float("nan"), float("nan")
        a = np.fromiter(self.latencies_s, float)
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
        neighbours: Neighbours | None = None,
        sinks: tuple[StepSink, ...] = (),
    ) -> None:
        self.index = index
        self.controller = controller
        self.ap = autopilot
        self.director = director
        self.dt = 1.0 / rate_hz
        self.lockstep = lockstep
        self.neighbours = neighbours
        self.sinks = sinks
        self.stats = LoopStats()
        self.last: LoopStep | None = None
        self._state = FleetState.zeros(n_vehicles)
        self._ages = np.full(n_vehicles, np.inf)
        self._limits = controller.section.limits

    async def run(self) -> None:
        last_ms = -1
        next_tick = time.monotonic()
        while True:
            if self.lockstep:
                own = await self.ap.next_state(last_ms, timeout=5.0)
                if own is None:
                    continue
            else:
                next_tick += self.dt
                delay = next_tick - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                elif -delay > self.dt:
                    self.stats.deadline_misses += 1
                    next_tick = time.monotonic()
                own = self.ap.state
                if own is None:
                    continue
            last_ms = own.time_boot_ms
            await self._tick(own)

    async def _tick(self, own: OwnState) -> None:
        t = self.director.mission_time()
        phase = self.director.phase
        s, i = self._state, self.index
        if self.neighbours is not None and t is not None:
            if self.lockstep:
                await self.neighbours.wait_for(t - self.dt, timeout=0.05)
            self.neighbours.fill(s, self._ages, t)
        s.position[i], s.velocity[i] = own.position, own.velocity
        s.yaw[i], s.yaw_rate[i] = own.yaw, own.yaw_rate
        self._ages[i] = 0.0

        output = None
        acceleration = np.zeros(3)
        yaw_rate = 0.0
        if phase is FlightPhase.FLYING and t is not None:
            output = self.controller.step(t, s, self.dt)
            acceleration, yaw_rate = output.acceleration[0], float(output.yaw_rate[0])
        acceleration, yaw_rate = self._last_line(acceleration, yaw_rate)
        self.ap.send_acceleration(acceleration, yaw_rate, own.time_boot_ms)
        latency = time.monotonic() - own.received_monotonic
        self.stats.ticks += 1
        self.stats.latencies_s.append(latency)

        command = np.zeros(4) if output is None else output.command[0]
        s.acceleration[i] = command
        if self.neighbours is not None and t is not None:
            self.neighbours.publish(t, own, command, flags=0)
        step = LoopStep(
            t if t is not None else float("nan"),
            own.time_boot_ms,
            phase,
            own,
            acceleration,
            yaw_rate,
            output,
            self._ages.copy(),
            latency,
        )
        self.last = step
        for sink in self.sinks:
            sink.write(step)

    def _last_line(self, acc: np.ndarray, yaw_rate: float) -> tuple[np.ndarray, float]:
        """Never send NaN, inf or anything beyond the configured limits."""
        lim = self._limits
        if not (np.isfinite(acc).all() and np.isfinite(yaw_rate)):
            self.stats.non_finite_commands += 1
            return np.zeros(3), 0.0
        acc = np.array(acc, dtype=float)
        horizontal = float(np.hypot(acc[0], acc[1]))
        if horizontal > lim.max_acc_xy_m_s2:
            acc[:2] *= lim.max_acc_xy_m_s2 / horizontal
        acc[2] = min(max(acc[2], -lim.max_acc_down_m_s2), lim.max_acc_up_m_s2)
        return acc, min(max(yaw_rate, -lim.max_yaw_rate_rad_s), lim.max_yaw_rate_rad_s)
