"""Plane geometry the view draws: the leaders' convex hull and the closest pair of vehicles.

Pure functions on plain sequences, shared by the live and the replayed view (and unit-tested
without a browser).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

Point = tuple[float, float]


def convex_hull(points: Sequence[Point]) -> list[Point]:
    """Counter-clockwise hull vertices (monotone chain); fewer than 3 points come back as given.

    Collinear points on an edge are dropped, duplicates collapse."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o: Point, a: Point, b: Point) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[Point] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[Point] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def closest_pair(
    positions: Mapping[str, Sequence[float]],
) -> tuple[str, str, float] | None:
    """The two vehicles nearest each other in 3-D, and their distance; None with fewer than two.

    O(n²): a fleet is tens of vehicles, refreshed a few tens of times a second."""
    ids = sorted(positions)
    best: tuple[str, str, float] | None = None
    for i, a in enumerate(ids):
        pa = positions[a]
        for b in ids[i + 1 :]:
            d = math.dist(pa, positions[b])
            if best is None or d < best[2]:
                best = (a, b, d)
    return best
