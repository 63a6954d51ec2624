"""Smooth scalar profiles shared by trajectories and formation switches.

The quintic smoothstep has zero velocity and acceleration at both ends, so anything built from it
is C2: the feed-forward accelerations the leaders receive never jump.
"""

from __future__ import annotations


def smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic s(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] (clamped), with ds/dx and d2s/dx2."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - 2.0 * x + x2),
        60.0 * x * (1.0 - 3.0 * x + 2.0 * x2),
    )


def smoothstep_integral(x: float) -> float:
    """Integral of :func:`smoothstep` from 0 to x (clamped to [0, 1]; equals 1/2 at 1)."""
    x = min(max(x, 0.0), 1.0)
    x2 = x * x
    return x2 * x2 * (2.5 - 3.0 * x + x2)


def blend(t: float, start: float, duration: float) -> tuple[float, float, float]:
    """Progress of a smooth transition starting at ``start`` lasting ``duration`` (0 = a step).

    Returns (s, ds/dt, d2s/dt2) with s going 0 -> 1.
    """
    if duration <= 0.0:
        return (1.0 if t >= start else 0.0), 0.0, 0.0
    s, ds, dds = smoothstep((t - start) / duration)
    return s, ds / duration, dds / (duration * duration)
