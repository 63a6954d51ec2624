"""The actuation model's per-step arithmetic, compiled (issue 11), bit-identical to the numpy form.

:class:`~companion.control.safety.lag.ActuationModel` keeps its ring buffer in Python; these
kernels do what took it ~30 numpy calls a step: the commands in force a dead time ago, the lag
update, and the predicted state. Sums over the buffer run oldest first from zero, as numpy's
einsum added them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from companion.control.jit import JIT


@njit(**JIT)
def count_at_or_before(starts, value):
    """np.searchsorted(starts, value, side="right") for sorted ``starts``."""
    lo, hi = 0, len(starts)
    while lo < hi:
        mid = (lo + hi) // 2
        if value < starts[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(**JIT)
def finite_commands(commands):
    """np.where(np.isfinite(commands), commands, 0.0) as a contiguous (N, 3) copy."""
    n = commands.shape[0]
    u = np.empty((n, 3))
    for j in range(n):
        for d in range(3):
            x = commands[j, d]
            u[j, d] = x if np.isfinite(x) else 0.0
    return u


@njit(**JIT)
def lag_step(estimate, starts, commands, t_prev, delay, gain, tol):
    """estimate + gain (u(t_prev - delay) - estimate), per axis, from the commands in force."""
    n = estimate.shape[0]
    out = np.empty((n, 3))
    last = len(starts) - 1
    for d in range(3):
        index = count_at_or_before(starts, (t_prev - delay[d]) + tol) - 1
        index = min(max(index, 0), last)
        for j in range(n):
            e = estimate[j, d]
            out[j, d] = e + gain[d] * (commands[index, j, d] - e)
    return out


@njit(**JIT)
def predicted(position, velocity, acc, lag, delay, starts, commands, t):
    """(y, y') theta ahead from the commands in the pipe (ActuationModel.predicted_state)."""
    n = position.shape[0]
    y, y_dot = np.empty((n, 3)), np.empty((n, 3))
    for j in range(n):
        for d in range(3):
            y[j, d] = position[j, d] + lag[d] * velocity[j, d]
            y_dot[j, d] = velocity[j, d] + lag[d] * acc[j, d]
    h_count = len(starts)
    if h_count == 0 or not (delay != 0.0).any():
        return y, y_dot
    width, moment = np.empty((h_count, 3)), np.empty((h_count, 3))
    for h in range(h_count):
        end = starts[h + 1] if h + 1 < h_count else t
        for d in range(3):
            lo = max(starts[h], t - delay[d])
            hi = max(end, lo)
            width[h, d] = hi - lo
            moment[h, d] = 0.5 * ((t - lo) ** 2 - (t - hi) ** 2)
    for j in range(n):
        for d in range(3):
            first, second = 0.0, 0.0
            for h in range(h_count):
                first += width[h, d] * commands[h, j, d]
                second += moment[h, d] * commands[h, j, d]
            y[j, d] = y[j, d] + y_dot[j, d] * delay[d] + second
            y_dot[j, d] = y_dot[j, d] + first
    return y, y_dot


@njit(**JIT)
def first_order_gain(lag, dt):
    """Discrete first-order step over ``dt`` per axis: 1 - exp(-dt / T), or 1 without a lag."""
    out = np.empty(3)
    for d in range(3):
        out[d] = -np.expm1(-(dt / lag[d])) if lag[d] > 0.0 else 1.0
    return out
