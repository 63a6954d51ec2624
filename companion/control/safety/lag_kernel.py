"""The actuation model's per-step arithmetic, compiled (issue 11), bit-identical to the numpy form.

:class:`~companion.control.safety.lag.ActuationModel` keeps its ring buffer in Python; these
kernels do what took it ~30 numpy calls a step: the commands in force a dead time ago, the lag
update, and the predicted state; :func:`advance` and :func:`observe_step` are a steady step of
the model and the safety filter's snapshot, each one call. Sums over the buffer run oldest first
from zero, as numpy's einsum added them.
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


@njit(**JIT)
def advance(commands, estimate, starts, command_buf, lo, hi, t_model, t, lag, delay, tol):
    """ActuationModel.update's steady step in one call: drop what is past the dead time, push
    the commands at ``t_model`` into the ring (not full: the caller compacts first) and step
    the lag to ``t``. -> (estimate, lo, hi)."""
    u = finite_commands(commands)
    horizon = t_model - delay.max()
    drop = count_at_or_before(starts[lo:hi], horizon + tol) - 1
    lo += max(0, drop)
    starts[hi] = t_model
    command_buf[hi] = u
    hi += 1
    gain = first_order_gain(lag, t - t_model)
    return lag_step(estimate, starts[lo:hi], command_buf[lo:hi], t_model, delay, gain, tol), lo, hi


@njit(**JIT)
def _freshness(t, t_prev, ages, unknown_until, lag, delay_max, theta, hold, change, tol):
    """Which states are fresh (see :class:`barrier.Fleet`), and their estimates' residual lag
    -> (fresh (N,), lag_error (N, 2)); ``unknown_until`` is updated in place.

    Fresh: stamped at the model's previous update, within ``command_hold_s``, so the command the
    model just recorded for the last step is the one the vehicle flew; and no command the model
    did not know is still in its dead-time window. An unknown command (a late or lost packet, a
    reset) leaves the estimate of the actual acceleration off by at most the command change
    bound, decaying with the lag once it has passed the dead time. ``np.exp`` here is libm's,
    as numpy's float64 exp is on CPUs without AVX-512F (this box): the same bits."""
    n = len(ages)
    step = t - t_prev
    fresh = np.empty(n, dtype=np.bool_)
    lag_error = np.empty((n, 2))
    for j in range(n):
        a = ages[j]
        known = (a == 0.0) or ((np.abs(a - step) <= tol) and (a <= hold + tol))
        if not known:
            unknown_until[j] = t
        clean = unknown_until[j] <= (t_prev - delay_max) + tol
        since = (t_prev - unknown_until[j]) - theta
        since = since if (since >= 0.0 or since != since) else 0.0  # np.maximum(x, 0.0)
        off = change * np.exp(-since / lag) if lag > 0.0 else 0.0
        velocity_error = lag * off
        ok = known and a > 0.0 and clean and velocity_error < change * a
        fresh[j] = ok
        velocity_error = velocity_error if ok else 0.0
        lag_error[j, 0] = velocity_error
        lag_error[j, 1] = velocity_error * theta
    return fresh, lag_error


@njit(**JIT)
def observe_step(
    t, t_prev, position, velocity, estimate, previous, lag, delay, starts, commands, ages, until, c
):
    """SafetyFilter.observe's arithmetic in one call -> (y, y', fresh, lag_error): which states
    are fresh (``until``: the end of each vehicle's latest unknown step, updated in place;
    ``c`` = (command_hold_s, command change, age tolerance)) and every flat state theta ahead,
    a fresh one's predicted from the model's previous update (at ``t_prev``, ``previous``)."""
    y, y_dot = predicted(position, velocity, estimate, lag, delay, starts, commands, t)
    fresh, lag_error = _freshness(
        t, t_prev, ages, until, lag[0], delay.max(), delay[0], c[0], c[1], c[2]
    )
    if fresh.any():
        prev_y, prev_y_dot = predicted(
            position, velocity, previous, lag, delay, starts, commands, t_prev
        )
        for j in range(len(fresh)):
            if fresh[j]:
                for d in range(3):
                    y[j, d], y_dot[j, d] = prev_y[j, d], prev_y_dot[j, d]
    return y, y_dot, fresh, lag_error
