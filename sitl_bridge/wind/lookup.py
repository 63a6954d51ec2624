"""The wind grid's linear interpolation, compiled: one call instead of the dozen numpy
operations (about 15 µs a control step) that :meth:`VonKarmanWind.sample` cost before.

The same float operations in the same order as the numpy code it replaced (clip into the grid,
index ``int(x)`` capped at the last interval, ``lo + (hi - lo) * frac``, then the ramp's scale),
so a run's wind is unchanged bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sitl_bridge.jit import JIT


@njit(**JIT)
def interpolate(
    table: np.ndarray,
    x: np.ndarray,
    base: np.ndarray,
    last: float,
    top: int,
    scale: float,
    out: np.ndarray,
) -> int:
    """Fill ``out`` (N, 3) from ``table`` at grid coordinates ``x`` (N,), vehicle r's field
    starting at row ``base[r]``; -> how many coordinates were clipped into [0, last], or -1 if
    one is NaN (``out`` is then unspecified)."""
    clipped = 0
    for r in range(x.shape[0]):
        xr = x[r]
        if xr != xr:
            return -1
        if xr < 0.0:
            xr = 0.0
            clipped += 1
        elif xr > last:
            xr = last
            clipped += 1
        i = int(xr)
        if i > top:
            i = top
        frac = xr - i
        j = i + base[r]
        for c in range(3):
            lo = table[j, c]
            value = lo + (table[j + 1, c] - lo) * frac
            if scale != 1.0:
                value *= scale
            out[r, c] = value
    return clipped
