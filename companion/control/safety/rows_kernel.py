"""The barrier rows of :mod:`companion.control.safety.barrier`, compiled: one pass over the pairs.

Element by element the same operations, in the same order, as the vectorised numpy form they
replaced (kept as the oracle in tests/reference/safety_numpy.py): a numpy call costs about a
microsecond whatever its size, and the rows of one vehicle took ~60 of them. Three-term dot
products add (x0 + x2) + x1, the order numpy's einsum adds them on this AVX-512 box, so the
records of earlier runs are reproduced byte for byte.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from companion.control.jit import JIT

_MAX = np.finfo(np.float64).max


@njit(**JIT)
def _max0(x):
    """np.maximum(x, 0.0): NaN stays NaN."""
    return x if (x >= 0.0 or x != x) else 0.0


@njit(**JIT)
def _min(x, y):
    """np.minimum(x, y): NaN in x stays NaN."""
    return x if (x <= y or x != x) else y


@njit(**JIT)
def _nanmin(x):
    """x.min(): the first NaN wins, as numpy's."""
    m = x[0]
    for j in range(1, len(x)):
        if m != m:
            break
        if x[j] < m or x[j] != x[j]:
            m = x[j]
    return m


@njit(**JIT)
def _dot3(a0, a1, a2, b0, b1, b2):
    return (a0 * b0 + a2 * b2) + a1 * b1


@njit(**JIT)
def _finite_command(command):
    """np.nan_to_num: NaN -> 0, inf -> the largest float (a corrupt broadcast)."""
    out = command.copy()
    for j in range(out.shape[0]):
        for d in range(3):
            x = out[j, d]
            if x != x:
                out[j, d] = 0.0
            elif x == np.inf:
                out[j, d] = _MAX
            elif x == -np.inf:
                out[j, d] = -_MAX
    return out


@njit(**JIT)
def silent_reach_one(age, speed, command, vmax, stops, t1, brake, hold, delta):
    """(R, R', R''+) of one silent vehicle: :func:`barrier.silent_reach` element by element."""
    linear = vmax * age
    if not stops:
        return linear, vmax, 0.0
    push = _min(command, vmax) + delta
    v0 = _min(speed, vmax)
    flying = _min(age, t1)
    reach = v0 * flying + 0.5 * push * flying**2
    rate = v0 + push * flying
    accel = push if age < t1 else 0.0
    braking = _max0(age - t1)
    if braking > 0:
        v1 = v0 + push * t1
        u = _min(braking, v1 / brake)
        reach = reach + (v1 * u - 0.5 * brake * u**2)
        rate = _max0(v1 - brake * u)
        ramp = v1 / brake
        ramp = ramp if (ramp >= 0.5 or ramp != ramp) else 0.5
        reach = reach + hold * _min(braking / ramp, 1.0)
        rate = rate + (hold / ramp if braking < ramp else 0.0)
    if reach <= linear:
        return reach, rate, accel
    return linear, vmax, 0.0


@njit(**JIT)
def _extrapolated(fleet_y, fleet_y_dot, command, ages, aged):
    """Every heard state carried over its age with its broadcast command."""
    y, y_dot = fleet_y.copy(), fleet_y_dot.copy()
    if aged:
        for j in range(len(ages)):
            a = ages[j]
            for d in range(3):
                y[j, d] = fleet_y[j, d] + fleet_y_dot[j, d] * a + 0.5 * command[j, d] * (a * a)
                y_dot[j, d] = fleet_y_dot[j, d] + command[j, d] * a
    return y, y_dot


@njit(**JIT)
def _heard(y, y_dot, ages, landed):
    n = len(ages)
    heard = np.empty(n, dtype=np.bool_)
    for j in range(n):
        ok = not landed[j] and np.isfinite(ages[j])
        for d in range(3):
            ok = ok and np.isfinite(y[j, d]) and np.isfinite(y_dot[j, d])
        heard[j] = ok
    return heard


@njit(**JIT)
def _balls(silent, ages, velocity, command, reach_args):
    """(reach, rate, accel) of every silent vehicle (zeros elsewhere)."""
    n = len(ages)
    out = np.zeros((3, n))
    vmax, stops, t1 = reach_args[0], reach_args[1] > 0.0, reach_args[2]
    brake, hold, delta = reach_args[3], reach_args[4], reach_args[5]
    for j in range(n):
        if silent[j]:
            v = velocity[j]
            c = command[j]
            speed = math.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])
            cmd = math.sqrt((c[0] * c[0] + c[1] * c[1]) + c[2] * c[2])
            r = silent_reach_one(ages[j], speed, cmd, vmax, stops, t1, brake, hold, delta)
            out[0, j], out[1, j], out[2, j] = r
    return out


@njit(**JIT)
def _age_terms(i, j, silent, ages, fresh, lag_err, change_bound, delta):
    """What the states' ages add to pair (i, j): -> (radius from j's age, from i's, from the
    estimates' residual lag, velocity bound). A fresh or own state's command is known."""
    stale = 0.0 if silent[j] else ages[j]
    known = j == i or fresh[j]
    err_j = 0.0 if silent[j] else (0.0 if known else change_bound) + delta
    err_v = err_j * stale + delta * ages[i]
    lag_p = 0.0
    theirs = fresh[j] and not silent[j]
    if fresh[i] or theirs:  # the actuation estimates' residual lag
        mine_v = lag_err[i, 0] if fresh[i] else 0.0
        mine_p = (lag_err[i, 1] + lag_err[i, 0] * ages[i]) if fresh[i] else 0.0
        other_v = lag_err[j, 0] if theirs else 0.0
        other_p = (lag_err[j, 1] if theirs else 0.0) + other_v * stale
        lag_p = mine_p + other_p
        err_v = err_v + (mine_v + other_v)
    return 0.5 * err_j * stale**2, 0.5 * delta * ages[i] ** 2, lag_p, err_v


@njit(**JIT)
def pair_kernel(
    own, fleet_y, fleet_y_dot, position, velocity, command, ages, landed, coop, fresh, lag_err, p
):
    """-> (normal (k, N, 3), bound, considered, h (k, N), silent (N,)); ``p`` the parameters
    (keep-out, command change, disturbance, silent_after, radius, k1, k2, share, then the six
    of :func:`silent_reach_one` from vmax); ``fresh``, ``lag_err``: :class:`barrier.Fleet`."""
    keep_out, change_bound, delta, silent_after, radius_m, k1, k2, share = p[:8]
    k, n = len(own), len(ages)
    cmd = command if np.isfinite(command).all() else _finite_command(command)
    aged = (ages != 0.0).any()
    y, y_dot = _extrapolated(fleet_y, fleet_y_dot, cmd, ages, aged)
    heard = _heard(y, y_dot, ages, landed)
    silent = heard & (ages > silent_after)
    any_silent = silent.any()
    balls = _balls(silent, ages, velocity, cmd, p[8:]) if any_silent else np.zeros((3, n))
    keeps_course = heard & ~silent & ~coop
    normal = np.empty((k, n, 3))
    bound, h_out = np.empty((k, n)), np.empty((k, n))
    considered = np.empty((k, n), dtype=np.bool_)
    for r in range(k):
        i = own[r]
        mi, mv = y[i].copy(), y_dot[i].copy()
        for j in range(n):
            oj, vj = (position[j], np.zeros(3)) if silent[j] else (y[j], y_dot[j])
            p0, p1, p2 = mi[0] - oj[0], mi[1] - oj[1], mi[2] - oj[2]
            v0, v1, v2 = mv[0] - vj[0], mv[1] - vj[1], mv[2] - vj[2]
            radius, err_v = keep_out, 0.0
            if aged:
                q = _age_terms(i, j, silent, ages, fresh, lag_err, change_bound, delta)
                radius, err_v = radius + q[0] + q[1] + q[2], q[3]  # q[2] = 0 unless fresh
            growth, growth_rate = balls[1, j], balls[2, j]
            if any_silent:
                radius = radius + balls[0, j]
            dist = math.sqrt(_dot3(p0, p1, p2, p0, p1, p2))
            tiny = dist < 1e-9
            safe = 1e-9 if tiny else dist
            nrm = normal[r, j]
            nrm[0], nrm[1], nrm[2] = p0 / safe, p1 / safe, p2 / safe
            if tiny:  # coincident centres: separate along x, the lower index towards -x
                nrm[0], nrm[1], nrm[2] = (-1.0 if i < j else 1.0), 0.0, 0.0
            h = dist**2 - radius**2
            h_dot = 2.0 * _dot3(p0, p1, p2, v0, v1, v2) - 2.0 * safe * err_v
            rest = 2.0 * _max0(math.sqrt(_dot3(v0, v1, v2, v0, v1, v2)) - err_v) ** 2
            if any_silent:
                h_dot = h_dot - 2.0 * radius * growth
                rest = rest - 2.0 * growth**2 - 2.0 * radius * growth_rate
                rest = rest - 2.0 * safe * (delta if silent[j] else 2.0 * delta)
            else:
                rest = rest - 4.0 * delta * safe
            c = rest + (k1 + k2) * h_dot + k1 * k2 * h
            b = (1.0 if (silent[j] or not coop[j]) else share) * c / (2.0 * safe)
            if keeps_course[j]:  # its broadcast acceleration is assumed
                b = b - _dot3(nrm[0], nrm[1], nrm[2], cmd[j, 0], cmd[j, 1], cmd[j, 2])
            bound[r, j] = b
            ok = heard[j] and j != i and dist - (radius - keep_out) <= radius_m
            considered[r, j] = ok
            h_out[r, j] = h if ok else np.inf
    return normal, bound, considered, h_out, silent


@njit(**JIT)
def residuals(normal, u, bound, considered):
    """(k, N) -normal . u - bound where considered, -inf elsewhere (the filter's violation)."""
    k, n = bound.shape
    out = np.empty((k, n))
    for r in range(k):
        for j in range(n):
            a = normal[r, j]
            v = _dot3(-a[0], -a[1], -a[2], u[r, 0], u[r, 1], u[r, 2]) - bound[r, j]
            out[r, j] = v if considered[r, j] else -np.inf
    return out


@njit(**JIT)
def summary(out, nominal, h, considered, residual, active_tol):
    """-> (correction (k,), active (k, N), min_h (k,), considered count (k,))."""
    k, n = h.shape
    correction, min_h = np.empty(k), np.full(k, np.inf)
    count = np.zeros(k, dtype=np.int64)
    active = np.empty((k, n), dtype=np.bool_)
    for r in range(k):
        d0, d1, d2 = out[r, 0] - nominal[r, 0], out[r, 1] - nominal[r, 1], out[r, 2] - nominal[r, 2]
        correction[r] = math.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
        if n:
            min_h[r] = _nanmin(h[r])
        for j in range(n):
            active[r, j] = considered[r, j] and residual[r, j] >= -active_tol
            count[r] += considered[r, j]
    return correction, active, min_h, count


@njit(**JIT)
def detour_push(normal, violation, tol):
    """sum_j blocked_j right_j: each blocking vehicle's violation along the unit vector right of
    it (filter._detour before its stall scaling), rows added in order."""
    n = len(violation)
    out = np.zeros(3)
    for j in range(n):
        b = violation[j] if violation[j] > tol else 0.0
        r0, r1 = normal[j, 1], -normal[j, 0]
        norm = math.sqrt((r0 * r0 + r1 * r1) + 0.0 * 0.0)
        if norm > 1e-9:
            r0, r1, r2 = r0 / norm, r1 / norm, 0.0 / norm
        else:
            r0, r1, r2 = 0.0, 0.0, 0.0
        if j == 0:
            out[0], out[1], out[2] = b * r0, b * r1, b * r2
        else:
            out[0] += b * r0
            out[1] += b * r1
            out[2] += b * r2
    return out


@njit(**JIT)
def filter_rows(
    own, fleet_y, fleet_y_dot, position, velocity, command, ages, landed, coop, fresh, lag_err, p,
    nominal, violation_tol, active_tol
):  # fmt: skip
    """SafetyFilter.filter up to its QPs in one call -> (the five of :func:`pair_kernel`, the
    nominal commands' violation (k, N), blocked (k,): a row violated beyond ``violation_tol``,
    whether any is, :func:`summary` of the nominal commands: the step's when none is)."""
    normal, bound, considered, h, silent = pair_kernel(
        own, fleet_y, fleet_y_dot, position, velocity, command, ages, landed, coop, fresh,
        lag_err, p
    )  # fmt: skip
    violation = residuals(normal, nominal, bound, considered)
    k, n = bound.shape
    blocked = np.zeros(k, dtype=np.bool_)
    for r in range(k):
        for j in range(n):
            if violation[r, j] > violation_tol:
                blocked[r] = True
    correction, active, min_h, count = summary(
        nominal, nominal, h, considered, violation, active_tol
    )
    rows = (normal, bound, considered, h, silent)
    return rows, violation, blocked, blocked.any(), (correction, active, min_h, count)
