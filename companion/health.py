"""Loop health: is this companion fast enough, and its inputs fresh enough, to fly the law?

The law and the safety filter are designed for a tick every control period on states a few
periods old (docs/safety.md: 0.05 s actuation delay, mesh states older than 0.5 s are "silent").
A starved companion (a loaded CPU, thermal throttling, a flood) breaks that silently: ticks come
late, and states queued in a socket look fresh when they are read. :class:`LoopHealth` watches
both every tick and says when to stop flying the law (the loop then brakes and the flight
director hands the vehicle to PX4 Hold, docs/companion.md); it turns healthy again only after
``resume_after_s`` without a fault.

The own state's age counts from when the *autopilot* stamped it, not from when it was read: the
offset between this clock and the autopilot's (``received_monotonic - time_boot_ms``) is
tracked at its lowest (the least-delayed message), rising at most ``clock_drift`` s/s, so a
state that waited in a queue shows its wait. Pure logic: every time is handed in.
"""

from __future__ import annotations

import gc
import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion.config import FleetConfig, TableReader


class HealthFault(StrEnum):
    """Why the loop stopped flying the law."""

    OVERRUN = "overrun"
    """Too many ticks in the window ran late or took longer than a period."""
    GAP = "gap"
    """One gap between two ticks longer than ``max_gap_s``."""
    OWN_STALE = "own_stale"
    """The autopilot's state is older than ``max_own_age_s``."""
    NEIGHBOURS_STALE = "neighbours_stale"
    """Even the freshest heard vehicle is older than ``max_neighbour_age_s``: the own mesh
    receive path (not one neighbour) is behind."""


@dataclass(frozen=True)
class HealthSettings:
    """``[health]``: when the loop gives the vehicle to PX4 Hold (docs/companion.md)."""

    enabled: bool = True
    """Watch the loop in real time (lockstep ticks are paced by the simulator: never watched)."""
    window_s: float = 1.0
    """Window over which overrunning ticks are counted, s."""
    overrun_s: float = 0.05
    """A tick that starts later than this, or computes for longer, overran (the safety filter
    models 0.05 s of actuation delay; a tick a period or two late is within it)."""
    max_overrun_fraction: float = 0.3
    """More than this fraction of the window's ticks overrunning is a fault."""
    max_gap_s: float = 0.15
    """One gap between tick starts longer than this is a fault at once (15 periods at 100 Hz)."""
    max_own_age_s: float = 0.25
    """Own state older than this (from the autopilot's stamp) on ``stale_ticks`` ticks in a row,
    or twice as old once, is a fault (a delay the law's ~0.35 s delay margin at lambda = 3 and
    the safety filter's 0.05 s actuation model do not cover)."""
    max_neighbour_age_s: float = 0.3
    """Freshest heard vehicle older than this on ``stale_ticks`` ticks in a row is a fault
    (15 mesh periods at 50 Hz; one silent neighbour is the safety filter's job)."""
    stale_ticks: int = 10
    """Consecutive stale ticks before a staleness fault."""
    resume_after_s: float = 3.0
    """Fault-free time before the law flies again, s."""
    clock_drift: float = 0.5
    """How fast the estimated autopilot clock offset may rise, s/s. Real clocks drift by ppm,
    but a loaded SITL bridge runs at half speed (real-time factor 0.47 measured for the paper
    fleet at load 20): that is tolerated, while a queue growing faster than this, or a state
    not renewed for ``max_own_age_s``, is still caught. Lower it on real autopilots."""


def parse_health_section(config: FleetConfig) -> HealthSettings:
    """``[health]`` -> :class:`HealthSettings` (bad keys are one line naming them)."""
    r = TableReader(config.subsystem_tables.get("health", {}), "health")
    d = HealthSettings()
    settings = HealthSettings(
        enabled=r.boolean("enabled", d.enabled),
        window_s=r.number("window_s", d.window_s, positive=True, maximum=60.0),
        overrun_s=r.number("overrun_s", d.overrun_s, positive=True, maximum=10.0),
        max_overrun_fraction=r.number(
            "max_overrun_fraction", d.max_overrun_fraction, positive=True, maximum=1.0
        ),
        max_gap_s=r.number("max_gap_s", d.max_gap_s, positive=True, maximum=10.0),
        max_own_age_s=r.number("max_own_age_s", d.max_own_age_s, positive=True, maximum=10.0),
        max_neighbour_age_s=r.number(
            "max_neighbour_age_s", d.max_neighbour_age_s, positive=True, maximum=10.0
        ),
        stale_ticks=int(r.number("stale_ticks", d.stale_ticks, minimum=1, maximum=1000)),
        resume_after_s=r.number("resume_after_s", d.resume_after_s, positive=True, maximum=600.0),
        clock_drift=r.number("clock_drift", d.clock_drift, positive=True, maximum=1.0),
    )
    r.done()
    return settings


class ClockOffset:
    """Lowest ``received - stamp`` seen, rising at most ``drift`` s/s: queueing shows as age."""

    def __init__(self, drift: float) -> None:
        self.drift = drift
        self.offset: float | None = None
        self._at = 0.0

    def observe(self, stamp_s: float, received: float) -> None:
        x = received - stamp_s
        if self.offset is None or x <= self.offset:
            self.offset = x
        else:
            self.offset = min(x, self.offset + self.drift * max(0.0, received - self._at))
        self._at = received

    def age(self, stamp_s: float, now: float) -> float:
        """How old a state stamped ``stamp_s`` is at ``now`` on this clock."""
        if self.offset is None:
            return math.inf
        return max(0.0, now - self.offset - stamp_s)


@dataclass(frozen=True)
class HealthVerdict:
    """One tick's judgement (``LoopHealth.last``; telemetry and the recorder read it)."""

    healthy: bool
    """Fly the law."""
    fault: HealthFault | None
    """What tripped (kept until healthy again)."""
    changed: bool
    """``healthy`` changed on this tick."""
    own_age_s: float
    """Own state's age from the autopilot's stamp, s."""
    neighbour_age_s: float
    """Freshest heard vehicle's age, s (inf: none heard)."""
    gap_s: float
    """Time since the previous tick started, s."""
    overrun_fraction: float
    """Share of the window's ticks that overran."""


def freeze_startup_heap() -> int:
    """Move every object alive after start-up out of the collector's reach; returns how many.

    The companion holds about 127,000 tracked objects once pymavlink, numba and the law are
    loaded, and a full collection of them takes 53 ms on this box (more on a loaded one): a
    tick gap the watchdog punishes with a PX4 Hold. Frozen, a full collection scans only what
    was made since (0.0 ms measured). Start-up objects live as long as the process anyway."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


BRAKE_TIME_S = 0.5
"""Time constant of the unhealthy loop's velocity brake and of the no-climb cap."""


def brake(velocity: np.ndarray) -> np.ndarray:
    """The unhealthy loop's command: damp the velocity (ENU), no law, no state but its own."""
    return -np.asarray(velocity, dtype=float) / BRAKE_TIME_S


def no_climb(acceleration: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """``acceleration`` with its upward part cut to what stops a descent: a degraded command
    may push away or down, never climb away."""
    out = np.array(acceleration, dtype=float)
    out[2] = min(out[2], max(0.0, -float(velocity[2]) / BRAKE_TIME_S))
    return out


HEALTH_COLUMNS = ("health", "own_age_ms")
"""Recorder columns from the watchdog: ``ok`` or the fault, and the own state's age (ms)."""


def health_columns(verdict: HealthVerdict | None) -> tuple[str, float]:
    """This tick's values of :data:`HEALTH_COLUMNS` (``""`` and NaN when not watched)."""
    if verdict is None:
        return "", math.nan
    state = "ok" if verdict.healthy else (verdict.fault.value if verdict.fault else "unhealthy")
    return state, 1e3 * verdict.own_age_s


class LoopHealth:
    """Per-tick watchdog of one control loop (see module docstring)."""

    def __init__(self, settings: HealthSettings, period_s: float) -> None:
        self.settings = settings
        self.period_s = period_s
        self.clock = ClockOffset(settings.clock_drift)
        self.faults = dict.fromkeys(HealthFault, 0)
        """Times each fault tripped the watchdog."""
        self.unhealthy_s = 0.0
        """Total time spent unhealthy, s."""
        self.last: HealthVerdict | None = None
        self._ticks: deque[tuple[float, bool]] = deque()
        self._first: float | None = None
        self._previous: float | None = None
        self._stale_own = self._stale_mesh = 0
        self._fault: HealthFault | None = None
        self._clean_since = 0.0
        self._seen_stamp: float | None = None

    @classmethod
    def for_fleet(cls, config: FleetConfig) -> LoopHealth | None:
        """The watchdog ``[health]`` asks for at the control rate (None when disabled)."""
        settings = parse_health_section(config)
        if not settings.enabled:
            return None
        return cls(settings, 1.0 / config.controller.rate_hz)

    @property
    def healthy(self) -> bool:
        return self._fault is None

    def observe(
        self,
        now: float,
        late_s: float,
        compute_s: float,
        own_stamp_s: float,
        own_received: float,
        neighbour_ages: np.ndarray,
    ) -> HealthVerdict:
        """One tick at monotonic ``now``: its lateness, the previous tick's compute time, the
        own state's autopilot stamp and arrival, the ages of the other heard vehicles."""
        s = self.settings
        if own_stamp_s != self._seen_stamp:
            self.clock.observe(own_stamp_s, own_received)
            self._seen_stamp = own_stamp_s
        own_age = self.clock.age(own_stamp_s, now)
        ages = np.asarray(neighbour_ages, dtype=float)
        ages = ages[np.isfinite(ages)]
        freshest = float(ages.min()) if ages.size else math.inf
        gap = 0.0 if self._previous is None else now - self._previous
        self._previous = now
        fraction = self._overruns(now, late_s > s.overrun_s or compute_s > s.overrun_s)
        self._stale_own = self._stale_own + 1 if own_age > s.max_own_age_s else 0
        self._stale_mesh = self._stale_mesh + 1 if freshest > s.max_neighbour_age_s else 0
        if not ages.size:
            self._stale_mesh = 0
        fault = self._detect(gap, fraction, own_age)
        was = self.healthy
        self._update(now, fault, gap)
        verdict = HealthVerdict(
            self.healthy, self._fault, self.healthy != was, own_age, freshest, gap, fraction
        )
        self.last = verdict
        return verdict

    def _overruns(self, now: float, overran: bool) -> float:
        window = self.settings.window_s
        if self._first is None:
            self._first = now
        self._ticks.append((now, overran))
        while self._ticks and self._ticks[0][0] < now - window:
            self._ticks.popleft()
        if now - self._first < window:
            return 0.0  # not a full window yet: a slow start is not a verdict
        expected = max(len(self._ticks), window / self.period_s)
        return sum(1 for _, o in self._ticks if o) / expected

    def _detect(self, gap: float, fraction: float, own_age: float) -> HealthFault | None:
        s = self.settings
        if gap > s.max_gap_s:
            return HealthFault.GAP
        if fraction > s.max_overrun_fraction:
            return HealthFault.OVERRUN
        if self._stale_own >= s.stale_ticks or own_age > 2.0 * s.max_own_age_s:
            return HealthFault.OWN_STALE
        if self._stale_mesh >= s.stale_ticks:
            return HealthFault.NEIGHBOURS_STALE
        return None

    def _update(self, now: float, fault: HealthFault | None, gap: float) -> None:
        if self._fault is not None:
            self.unhealthy_s += gap
        if fault is not None:
            if self._fault is None:
                self._fault = fault
                self.faults[fault] += 1
            self._clean_since = now
        elif self._fault is not None and now - self._clean_since >= self.settings.resume_after_s:
            self._fault = None


def health_telemetry(health: LoopHealth | None, director) -> dict | None:
    """The ``health`` block of the bus telemetry (None when not watched)."""
    if health is None:
        return None
    v = health.last
    return {
        "healthy": health.healthy,
        "fault": None if v is None or v.fault is None else v.fault.value,
        "holding": director.health_hold,
        "own_age_ms": None if v is None else round(1e3 * v.own_age_s, 1),
        "faults": {k.value: n for k, n in health.faults.items() if n},
        "unhealthy_s": round(health.unhealthy_s, 3),
    }
