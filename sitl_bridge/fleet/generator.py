"""``fleet new``: generate a valid fleet file of any size, for scale tests and as a template.

Leaders sit on a polygon. Followers form rings inside it: ring 0 listens to pairs of adjacent
leaders (their targets are the polygon's edge midpoints), ring q to pairs of adjacent followers of
ring q-1 (a smaller polygon, turned by pi/M). Every follower is reached and every target is
distinct. The radius is scaled until every pair of final positions is at least three safety
distances apart. Every vehicle starts on the ground under its first-formation position, so the
template takes off without crossings (crossing starts are the safety filter's job to survive).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import parse_fleet_config
from companion.config.loader import build_graph
from companion.control.mission import polygon_offsets

MIN_DURATION_S = 1.0
"""The shortest mission ``fleet new`` writes: every scaled segment still has a length."""


def _weights(m: int, n: int) -> np.ndarray:
    """W of the generated graph (independent of the radius)."""
    ids = [f"L{k + 1}" for k in range(m)] + [f"F{k + 1}" for k in range(n)]
    neighbours = {vid: () for vid in ids}
    for k in range(n):
        ring, a = divmod(k, m)
        b = (a + 1) % m
        if ring == 0:
            heard = (f"L{a + 1}", f"L{b + 1}")
        else:
            heard = (f"F{(ring - 1) * m + a + 1}", f"F{(ring - 1) * m + b + 1}")
        neighbours[f"F{k + 1}"] = heard
    data = {
        "fleet": {"name": "probe", "safety_distance_m": 1.0},
        "mission": {
            "duration_s": 1.0,
            "formations": [{"name": "f", "start_s": 0.0, "shape": "polygon", "radius_m": 1.0}],
        },
        "vehicles": [
            {
                "id": v,
                "role": "leader" if v.startswith("L") else "follower",
                "neighbours": list(neighbours[v]),
                "initial": [0.0, 0.0, 0.0],
            }
            for v in ids
        ],
    }
    return build_graph(parse_fleet_config(data)).containment_weights, neighbours


def generate(
    leaders: int,
    followers: int,
    *,
    safety_distance_m: float = 0.3,
    duration_s: float = 60.0,
    name: str | None = None,
) -> str:
    """TOML text of a fleet with the given numbers of leaders and followers."""
    if leaders < 1 or followers < 0:
        raise ValueError("need at least one leader and no negative follower count")
    if followers and leaders < 3:
        raise ValueError("followers need at least 3 leaders (a hull with an inside)")
    if not duration_s >= MIN_DURATION_S:
        raise ValueError(
            f"--duration: a generated mission needs at least {MIN_DURATION_S:g} s "
            f"(take-off, figure, formation switch), got {duration_s:g}"
        )
    m, n = leaders, followers
    w, neighbours = _weights(m, n)
    unit = polygon_offsets(m, 1.0)[:, :3] if m > 1 else np.zeros((1, 3))
    targets = w @ unit if n else np.zeros((0, 3))
    radius = _radius(np.vstack([unit, targets]), safety_distance_m)
    name = name or f"gen-{m}l{n}f"
    lines = _sections(m, n, name, safety_distance_m, duration_s, radius)
    return "\n".join(lines + _vehicles(m, n, radius, radius * targets, neighbours))


def _radius(points: np.ndarray, safety_distance_m: float) -> float:
    """Scale of the unit formation so its closest pair is 3 safety distances apart (>= 1 m)."""
    if len(points) > 1:
        d = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
        closest = max(float(d.min()), 1e-3)
    else:
        closest = 1.0
    return max(1.0, 3.0 * safety_distance_m / closest)


@dataclass(frozen=True)
class _Timeline:
    """When each part of the generated mission happens, in seconds: the lengths are floored to
    the millisecond, so the numbers written are the ones the loader's segment-fit check adds."""

    duration: float
    """The mission, as written (``:g``)."""
    takeoff: float
    """The take-off's length: 4 s, or half the mission when it is shorter than 8 s."""
    figure_start: float
    """The lemniscate's start: after the take-off, a quarter of the mission in, 15 s at most."""
    ramp: float
    """The lemniscate's ramp in and out: 4 s, or what fits twice in what is left."""
    switch: float
    """The second formation's start: 70 % of the mission (to 0.1 s)."""
    transition: float
    """Its transition: 3 s, or 20 % of the mission, so it is reached before the end."""
    wind: float
    """The wind's start: half the mission (to 0.1 s)."""


def _timeline(duration_s: float) -> _Timeline:
    """Segments scaled to the duration: a short mission is legitimate and must load everywhere
    (``fleet check``/``sim``/``sitl`` and the companions refuse a segment that does not fit)."""
    d = float(f"{duration_s:g}")
    takeoff = _ms_floor(min(4.0, 0.5 * d))
    start = float(f"{max(takeoff, min(15.0, 0.25 * d)):g}")  # as written
    ramp = _ms_floor(min(4.0, 0.5 * (d - start)))
    switch = round(0.7 * d, 1)
    return _Timeline(
        d, takeoff, start, ramp, switch, _ms_floor(min(3.0, 0.2 * d)), round(0.5 * d, 1)
    )


def _ms_floor(x: float) -> float:
    return math.floor(x * 1000.0 + 1e-6) / 1000.0


def _sections(
    m: int, n: int, name: str, safety_distance_m: float, duration_s: float, radius: float
) -> list[str]:
    """Every table but the vehicles: fleet, controller, mission, formations, wind."""
    altitude = 2.0
    t = _timeline(duration_s)
    return [
        f"# Generated by `fleet new --leaders {m} --followers {n}`: a template and a scale test.",
        "[fleet]",
        f'name = "{name}"',
        f"safety_distance_m = {safety_distance_m:g}",
        "",
        "[controller]",
        'kind = "sgasmc"',
        "rate_hz = 50.0",
        "lambda = 3.0",
        "collision_avoidance = true",
        "",
        "[mission]",
        f"duration_s = {t.duration:g}",
        "",
        "[[mission.segments]]",
        'kind = "takeoff"',
        "start_s = 0.0",
        f"altitude_m = {altitude:g}",
        f"duration_s = {t.takeoff!r}",
        "",
        "[[mission.segments]]",
        'kind = "lemniscate"',
        f"start_s = {t.figure_start:g}",
        f"size_m = [{2.0 * radius:.3f}, {radius:.3f}, 0.5]",
        f"period_s = {max(20.0, 10.0 * radius):.1f}",
        f"ramp_s = {t.ramp!r}",
        "",
        "[[mission.formations]]",
        'name = "polygon"',
        "start_s = 0.0",
        'shape = "polygon"',
        f"radius_m = {radius:.3f}",
        "",
        "[[mission.formations]]",
        'name = "polygon-rotated"',
        f"start_s = {t.switch:g}",
        f"transition_s = {t.transition!r}",
        'shape = "polygon"',
        f"radius_m = {radius:.3f}",
        f"phase_rad = {math.pi / max(m, 1):.6f}",
        "",
        "[wind]",
        'model = "von_karman"',
        f"start_s = {t.wind:g}",
        'intensity = "light"',
        "mean_speed_m_s = 2.0",
        "",
    ]


def _vehicles(
    m: int, n: int, radius: float, start: np.ndarray, neighbours: dict[str, list[str]]
) -> list[str]:
    lines: list[str] = []
    lead = polygon_offsets(m, radius)[:, :3] if m > 1 else np.zeros((1, 3))
    for k in range(m):
        lines += [
            "[[vehicles]]",
            f'id = "L{k + 1}"',
            'role = "leader"',
            f"initial = [{lead[k, 0]:.3f}, {lead[k, 1]:.3f}, 0.0, 0.0]",
            "",
        ]
    for k in range(n):
        heard = ", ".join(f'"{x}"' for x in neighbours[f"F{k + 1}"])
        lines += [
            "[[vehicles]]",
            f'id = "F{k + 1}"',
            'role = "follower"',
            f"neighbours = [{heard}]",
            f"initial = [{start[k, 0]:.3f}, {start[k, 1]:.3f}, 0.0, 0.0]",
            "",
        ]
    return lines
