"""The mission: the virtual leader's trajectory and the leaders' time-varying formation.

Every companion evaluates the same mission from the same config and the same clock, so the
virtual leader needs no radio. Each segment starts and ends at rest, which makes the whole
reference C2 and gives the leaders analytic velocity and acceleration feed-forward.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.profiles import blend, smoothstep, smoothstep_integral

# --- segment specifications (validated by the config loader) ---------------------------------


@dataclass(frozen=True)
class Hold:
    """Stay where the previous segment ended."""

    start_s: float
    """Mission time the segment begins."""


@dataclass(frozen=True)
class Takeoff:
    """Climb vertically to ``altitude_m`` over ``duration_s`` (quintic), then hold."""

    start_s: float
    """Mission time the segment begins."""
    altitude_m: float
    """Target height above the ENU origin."""
    duration_s: float
    """Climb time."""


@dataclass(frozen=True)
class Goto:
    """Move in a straight line to ``position_m`` over ``duration_s`` (quintic), then hold."""

    start_s: float
    """Mission time the segment begins."""
    position_m: tuple[float, float, float]
    """Target position, ENU."""
    duration_s: float
    """Travel time."""


@dataclass(frozen=True)
class Land:
    """Descend vertically to z = 0 over ``duration_s``."""

    start_s: float
    """Mission time the segment begins."""
    duration_s: float
    """Descent time."""


@dataclass(frozen=True)
class Lemniscate:
    """A 3D figure of eight centred where the previous segment ended.

    x = ax sin(th), y = ay sin(2 th), z = az sin^2(th): the horizontal lemniscate of Gerono with
    the height rising on both lobes (the paper's "3D infinity"). The phase speed ramps smoothly
    from rest over ``ramp_s`` and back to rest before the next segment: C2 at both ends.
    """

    start_s: float
    """Mission time the segment begins."""
    size_m: tuple[float, float, float]
    """Half-extents (ax, ay, az): x in [-ax, ax], y in [-ay, ay], z in [0, az] about the centre."""
    period_s: float
    """Time of one lap at full speed."""
    ramp_s: float
    """Speed-up (and slow-down) time."""


Segment = Hold | Takeoff | Goto | Land | Lemniscate


@dataclass(frozen=True)
class Formation:
    """A leader formation and how it is entered."""

    name: str
    """Name for logs and plots."""
    start_s: float
    """Mission time the switch into this formation begins."""
    transition_s: float
    """Blend time from the previous formation (0 = a step, piecewise C1 as paper Assumption 2)."""
    offsets: Mapping[str, tuple[float, float, float, float]]
    """Leader id -> [dx, dy, dz, dyaw] relative to the virtual leader."""


# --- evaluation -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """Desired [x, y, z, yaw] with its first two derivatives; arrays shaped (..., 4)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _lemniscate_phase(seg: Lemniscate, tau: float, length: float) -> tuple[float, float, float]:
    """Phase th and its derivatives at local time tau in [0, length]."""
    omega = 2.0 * math.pi / seg.period_s
    ramp = seg.ramp_s
    tau = min(max(tau, 0.0), length)
    if ramp <= 0.0:
        return omega * tau, omega, 0.0
    if tau < ramp:
        x = tau / ramp
        s, ds, _ = smoothstep(x)
        return omega * ramp * smoothstep_integral(x), omega * s, omega * ds / ramp
    full = omega * (0.5 * ramp + (length - 2.0 * ramp))
    if tau <= length - ramp:
        return omega * (0.5 * ramp + tau - ramp), omega, 0.0
    x = (length - tau) / ramp
    s, ds, _ = smoothstep(x)
    return full + omega * ramp * (0.5 - smoothstep_integral(x)), omega * s, -omega * ds / ramp


def _lemniscate_offset(seg: Lemniscate, tau: float, length: float):
    th, thd, thdd = _lemniscate_phase(seg, tau, length)
    ax, ay, az = seg.size_m
    s1, c1 = math.sin(th), math.cos(th)
    s2, c2 = math.sin(2.0 * th), math.cos(2.0 * th)
    pos = (ax * s1, ay * s2, az * s1 * s1)
    vel = (ax * c1 * thd, 2.0 * ay * c2 * thd, az * s2 * thd)
    acc = (
        -ax * s1 * thd * thd + ax * c1 * thdd,
        -4.0 * ay * s2 * thd * thd + 2.0 * ay * c2 * thdd,
        2.0 * az * c2 * thd * thd + az * s2 * thdd,
    )
    return pos, vel, acc


class VirtualLeader:
    """Piecewise trajectory of the virtual leader xi_0(t) = [x, y, z, yaw]."""

    def __init__(
        self, start: Sequence[float], yaw_rad: float, segments: Sequence[Segment], duration_s: float
    ) -> None:
        self.duration_s = float(duration_s)
        self.yaw_rad = float(yaw_rad)
        self.segments = tuple(sorted(segments, key=lambda s: s.start_s))
        # Where each segment starts: the previous one's end point (every segment ends at rest).
        self._origins: list[np.ndarray] = []
        origin = np.asarray(start, dtype=float)
        for k, seg in enumerate(self.segments):
            self._origins.append(origin)
            end = self._segment_end(k)
            origin = origin + np.asarray(self._offset(k, end - seg.start_s)[0])

    def _segment_end(self, k: int) -> float:
        return self.segments[k + 1].start_s if k + 1 < len(self.segments) else self.duration_s

    def _offset(self, k: int, tau: float):
        """Displacement from the segment's origin, and its derivatives, at local time tau."""
        seg = self.segments[k]
        origin = self._origins[k] if k < len(self._origins) else None
        zero = (0.0, 0.0, 0.0)
        if isinstance(seg, Hold):
            return zero, zero, zero
        if isinstance(seg, Lemniscate):
            return _lemniscate_offset(seg, tau, self._segment_end(k) - seg.start_s)
        if isinstance(seg, Takeoff):
            assert origin is not None
            delta = np.array([0.0, 0.0, seg.altitude_m - origin[2]])
        elif isinstance(seg, Goto):
            assert origin is not None
            delta = np.asarray(seg.position_m) - origin
        else:  # Land
            assert origin is not None
            delta = np.array([0.0, 0.0, -origin[2]])
        s, ds, dds = blend(tau, 0.0, seg.duration_s)
        return tuple(s * delta), tuple(ds * delta), tuple(dds * delta)

    def evaluate(self, t: float) -> Reference:
        """xi_0 and its first two derivatives at mission time t (held outside [0, end])."""
        t = min(max(float(t), 0.0), self.duration_s)
        k = 0
        for i, seg in enumerate(self.segments):
            if seg.start_s <= t:
                k = i
        if not self.segments or t < self.segments[0].start_s:
            origin = self._origins[0] if self._origins else np.zeros(3)
            pos, vel, acc = origin, np.zeros(3), np.zeros(3)
        else:
            off, vel, acc = self._offset(k, t - self.segments[k].start_s)
            pos = self._origins[k] + np.asarray(off)
        return Reference(
            np.array([pos[0], pos[1], pos[2], self.yaw_rad]),
            np.array([vel[0], vel[1], vel[2], 0.0]),
            np.array([acc[0], acc[1], acc[2], 0.0]),
        )


class FormationSchedule:
    """The leaders' offsets h_j(t) with smooth switches between formations."""

    def __init__(self, leader_ids: Sequence[str], formations: Sequence[Formation]) -> None:
        self.leader_ids = tuple(leader_ids)
        self.formations = tuple(sorted(formations, key=lambda f: f.start_s))
        self._offsets = [
            np.array([f.offsets[lid] for lid in self.leader_ids], dtype=float)
            for f in self.formations
        ]

    def evaluate(self, t: float) -> Reference:
        """h, h' and h'' at time t; arrays shaped (m, 4)."""
        current = self._offsets[0]
        vel = np.zeros_like(current)
        acc = np.zeros_like(current)
        for k in range(1, len(self.formations)):
            f = self.formations[k]
            if t < f.start_s:
                break
            s, ds, dds = blend(t, f.start_s, f.transition_s)
            delta = self._offsets[k] - self._offsets[k - 1]
            current = self._offsets[k - 1] + s * delta
            vel, acc = ds * delta, dds * delta
        return Reference(current.copy(), vel, acc)

    def switch_to(self, name: str, at_s: float, transition_s: float | None = None) -> float:
        """Re-plan: from ``at_s`` blend into formation ``name`` (an operator command).

        Planned switches after ``at_s`` are dropped; a blend already under way finishes first
        (the switch is moved to its end), so the offsets stay C1. Returns the start used.
        """
        source = next((f for f in self.formations if f.name == name), None)
        if source is None:
            known = ", ".join(f.name for f in self.formations)
            raise ValueError(f"unknown formation {name!r} ({known})")
        kept = [f for f in self.formations if f.start_s <= at_s]
        last = kept[-1]
        start = max(at_s, last.start_s + last.transition_s)
        blend_s = source.transition_s if transition_s is None else transition_s
        if blend_s <= 0.0:
            blend_s = 2.0  # an operator switch is never a step: 2 s of quintic blend
        kept.append(Formation(source.name, start, blend_s, source.offsets))
        self.formations = tuple(kept)
        self._offsets = [
            np.array([f.offsets[lid] for lid in self.leader_ids], dtype=float)
            for f in self.formations
        ]
        return start

    def active(self, t: float) -> str:
        """Name of the formation being flown (or entered) at time t."""
        name = self.formations[0].name
        for f in self.formations:
            if t >= f.start_s:
                name = f.name
        return name


class Mission:
    """Virtual leader + formation: the desired state of every leader, xi_d,j = xi_0 + h_j."""

    def __init__(self, virtual_leader: VirtualLeader, formation: FormationSchedule) -> None:
        self.virtual_leader = virtual_leader
        self.formation = formation

    @property
    def duration_s(self) -> float:
        return self.virtual_leader.duration_s

    def leader_references(self, t: float) -> Reference:
        """Desired states of the leaders (in ``formation.leader_ids`` order), shaped (m, 4)."""
        vl = self.virtual_leader.evaluate(t)
        h = self.formation.evaluate(t)
        return Reference(
            vl.position + h.position, vl.velocity + h.velocity, vl.acceleration + h.acceleration
        )


# --- formation shapes for generated fleets --------------------------------------------------


def polygon_offsets(m: int, radius_m: float, phase_rad: float = 0.0) -> np.ndarray:
    """m leaders evenly on a horizontal circle, shaped (m, 4)."""
    angles = phase_rad + 2.0 * np.pi * np.arange(m) / m
    out = np.zeros((m, 4))
    out[:, 0] = radius_m * np.cos(angles)
    out[:, 1] = radius_m * np.sin(angles)
    return out


def tetrahedron_offsets(radius_m: float) -> np.ndarray:
    """Regular tetrahedron with circumradius ``radius_m``: a top vertex and a base triangle."""
    r = radius_m
    base_r = r * math.sqrt(8.0) / 3.0
    base_z = -r / 3.0
    out = np.zeros((4, 4))
    out[0, 2] = r
    for k in range(3):
        a = 2.0 * math.pi * k / 3.0
        out[k + 1, :3] = (base_r * math.cos(a), base_r * math.sin(a), base_z)
    return out
