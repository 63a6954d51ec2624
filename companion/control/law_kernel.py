"""The control law's element-wise work, compiled (issue 11): what numpy did in ~80 calls a step.

Each kernel does the float operations of the numpy code it replaced in the same order, so
commands and records are the same bit for bit (tests/unit/test_control_kernels.py). The
matrix products stay numpy's (``@`` is one BLAS call; its summation order is the library's).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from companion.control.jit import JIT

_TWO_PI = 2.0 * np.pi


@njit(**JIT)
def wrap1(angle):
    """frames.wrap for one angle: [-pi, pi)."""
    return (angle + np.pi) % _TWO_PI - np.pi


@njit(**JIT)
def pairwise_sum(x):
    """np.add.reduce over a contiguous row, in numpy's pairwise order."""
    n = len(x)
    if n < 8:
        res = -0.0
        for i in range(n):
            res += x[i]
        return res
    if n <= 128:
        r = x[:8].copy()
        i = 8
        while i < n - (n % 8):
            for j in range(8):
                r[j] += x[i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res += x[i]
            i += 1
        return res
    half = n // 2
    half -= half % 8
    return pairwise_sum(x[:half]) + pairwise_sum(x[half:])


@njit(**JIT)
def stack(position, yaw, velocity, yaw_rate):
    """xi = [p, yaw] and xi' = [v, yaw'] of every vehicle, (N, 4) each."""
    n = len(yaw)
    xi, xi_dot = np.empty((n, 4)), np.empty((n, 4))
    for j in range(n):
        for d in range(3):
            xi[j, d] = position[j, d]
            xi_dot[j, d] = velocity[j, d]
        xi[j, 3] = yaw[j]
        xi_dot[j, 3] = yaw_rate[j]
    return xi, xi_dot


@njit(**JIT)
def containment_errors(desired, desired_dot, xi, xi_dot, lead, fol, w, yaw_reference):
    """Finish xi_dc (its heading about the most-weighted leader, in place) -> (e_c, e_c')."""
    nf, nl = w.shape
    e, e_dot = np.empty((nf, 4)), np.empty((nf, 4))
    spread = np.empty(nl)
    for r in range(nf):
        yaw_ref = xi[lead[yaw_reference[r]], 3]
        for c in range(nl):
            spread[c] = w[r, c] * wrap1(xi[lead[c], 3] - yaw_ref)
        desired[r, 3] = wrap1(yaw_ref + pairwise_sum(spread))
        j = fol[r]
        for d in range(4):
            e[r, d] = desired[r, d] - xi[j, d]
            e_dot[r, d] = desired_dot[r, d] - xi_dot[j, d]
        e[r, 3] = wrap1(e[r, 3])
    return e, e_dot


@njit(**JIT)
def leader_rows(out, rows, slot, who, ref_position, ref_velocity, ref_acceleration, xi, xi_dot):
    """Tracking errors of the leader rows into ``out`` = (desired, error, surface, surface',
    feedforward), each (k, 4)."""
    desired, error, surface, surface_dot, feedforward = out[0], out[1], out[2], out[3], out[4]
    for q in range(len(rows)):
        r, s, j = rows[q], slot[q], who[q]
        for d in range(4):
            desired[r, d] = ref_position[s, d]
            e = ref_position[s, d] - xi[j, d]
            error[r, d] = wrap1(e) if d == 3 else e
            surface[r, d] = error[r, d]
            surface_dot[r, d] = ref_velocity[s, d] - xi_dot[j, d]
            feedforward[r, d] = ref_acceleration[s, d]


@njit(**JIT)
def follower_rows(out, rows, slot, xi_dc, e_c, surf, surf_dot, acc_dc, broadcast):
    """The follower rows of ``out`` (see :func:`leader_rows`) from the containment terms."""
    desired, error, surface, surface_dot, feedforward = out[0], out[1], out[2], out[3], out[4]
    for q in range(len(rows)):
        r, s = rows[q], slot[q]
        for d in range(4):
            desired[r, d] = xi_dc[s, d]
            error[r, d] = e_c[s, d]
            surface[r, d] = surf[q, d]
            surface_dot[r, d] = surf_dot[q, d]
            if broadcast:
                feedforward[r, d] = acc_dc[s, d]


@njit(**JIT)
def sliding_variable(surface, surface_dot, lam):
    """sigma = e' + lambda e."""
    return surface_dot + lam * surface


@njit(**JIT)
def command(feedforward, surface_dot, u, lam, rows, coupling, scale, avoid, broadcast):
    """xi''_cmd: feedforward + lambda e' - u; the avoiding followers' rows divided by 1 + d_i
    after their neighbours' feedforward error (``coupling``, one row per follower row)."""
    out = feedforward + lam * surface_dot - u
    if avoid:
        for q in range(len(rows)):
            r = rows[q]
            for d in range(4):
                c = lam[d] * surface_dot[r, d] - u[r, d]
                if broadcast:
                    c -= coupling[q, d]
                out[r, d] = feedforward[r, d] + c / scale[q, 0]
    return out


@njit(**JIT)
def _sign(x):
    """np.sign: 0 for either zero, NaN for NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@njit(**JIT)
def sgasmc_output(k, sigma):
    """-2 K |sigma|^1/2 sign(sigma) - (K^2 / 2) sigma (sliding.Sgasmc.output)."""
    out = np.empty_like(sigma)
    for r in range(sigma.shape[0]):
        for d in range(sigma.shape[1]):
            s, g = sigma[r, d], k[r, d]
            out[r, d] = -2.0 * g * (_sign(s) * math.sqrt(abs(s))) - 0.5 * g * g * s
    return out


@njit(**JIT)
def sgasmc_update(k, sigma, dt, freeze, sqrt_alpha, sqrt_beta):
    """K += dt K' in place, K' = alpha^1/2 |sigma|^1/2 - beta^1/2 K^2, frozen axes only down."""
    for r in range(sigma.shape[0]):
        for d in range(sigma.shape[1]):
            g = k[r, d]
            k_dot = sqrt_alpha * math.sqrt(abs(sigma[r, d])) - sqrt_beta * g * g
            if freeze[r, d] and k_dot > 0.0:
                k_dot = 0.0
            if not np.isfinite(k_dot):
                k_dot = 0.0
            x = g + dt * k_dot
            k[r, d] = x if (x >= 0.0 or x != x) else 0.0


@njit(**JIT)
def _clip(x, lo, hi):
    """np.minimum(np.maximum(x, lo), hi), NaN kept."""
    y = x if (x >= lo or x != x) else lo
    return y if (y <= hi or y != y) else hi


@njit(**JIT)
def limit(command, yaw_rate, primed, measured, dt, lim):
    """limits.CommandLimiter.apply: -> (command, saturated); ``yaw_rate``/``primed`` in place.

    ``lim`` = (max_acc_xy, max_acc_up, max_acc_down, max_yaw_acc, max_yaw_rate).
    """
    xy, up, down, yaw_acc_max, rate_max = lim[0], lim[1], lim[2], lim[3], lim[4]
    out = command.copy()
    k = out.shape[0]
    saturated = np.zeros(out.shape, dtype=np.bool_)
    for r in range(k):
        bad = False
        for d in range(4):
            if not np.isfinite(out[r, d]):
                out[r, d] = 0.0
                bad = True
        if bad:
            saturated[r, :] = True
        horizontal = np.hypot(out[r, 0], out[r, 1])
        if horizontal > xy:
            f = xy / horizontal
            out[r, 0] *= f
            out[r, 1] *= f
            saturated[r, 0] = saturated[r, 1] = True
        az = _clip(out[r, 2], -down, up)
        saturated[r, 2] |= az != out[r, 2]
        out[r, 2] = az
        yaw_acc = _clip(out[r, 3], -yaw_acc_max, yaw_acc_max)
        saturated[r, 3] |= yaw_acc != out[r, 3]
        out[r, 3] = yaw_acc
        if not primed[r] and np.isfinite(measured[r]):
            yaw_rate[r] = measured[r]
            primed[r] = True
        rate = yaw_rate[r] + dt * yaw_acc
        clipped = _clip(rate, -rate_max, rate_max)
        saturated[r, 3] |= clipped != rate
        yaw_rate[r] = clipped if np.isfinite(clipped) else 0.0
    return out, saturated
