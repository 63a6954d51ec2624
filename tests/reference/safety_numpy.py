"""The numpy form before issue 11's kernels: the oracle of tests/unit/test_control_kernels.py.

tests/unit/test_control_kernels.py checks the kernel against it bit for bit, and
tests/bench/bench_safety.py times it beside the kernel. The original module docstring follows.

Second-order barrier constraints between each controlled vehicle and every vehicle it hears.

States are the lag-free predicted ones of :mod:`companion.control.safety.lag` (y'' = u). For a
pair with relative state (y, y') and keep-out radius R(t),

    h = |y|^2 - R^2,    psi1 = h' + k1 h,    psi2 = psi1' + k2 psi1 = h'' + (k1 + k2) h' + k1 k2 h

with h'' = 2|y'|^2 + 2 y.(u_i - u_j) - 2 R'^2 (R'' = 0). Keeping psi2 >= 0 under the worst case
of the stated error bounds keeps psi1 >= 0 and then h >= 0 (docs/safety.md). The condition is
linear in the own command: each row reads ``n . u_i >= -bound`` with n the unit vector from the
other vehicle to this one, i.e. ``A u <= b`` with ``A = -n`` and ``b = bound``.

Three kinds of others: cooperating vehicles (heard recently, running the same filter) enforce
``1 - share`` of the pair's constraint themselves; non-cooperating heard vehicles are assumed to
keep their broadcast acceleration; silent vehicles are balls around their last known position
growing at ``silent_speed_m_s``, kept clear of entirely by this vehicle.
"""

from __future__ import annotations

import numpy as np

from companion.control.safety.barrier import Fleet, PairRows
from companion.control.safety.settings import SafetySettings


def pair_rows(
    settings: SafetySettings,
    keep_out_m: float,
    command_change_m_s2: float,
    own: np.ndarray,
    fleet: Fleet,
) -> PairRows:
    """All rows at once, vectorised over own vehicles and others.

    Heard states are extrapolated over their age with their broadcast commands; how far the true
    acceleration may have moved from the broadcast meanwhile (``command_change_m_s2``, zero for
    the own vehicles, whose commands are known) widens the keep-out radius and the velocity bound.
    """
    s = settings
    delta = s.disturbance_m_s2
    ages = fleet.ages
    n = len(ages)
    cmd = fleet.command if np.isfinite(fleet.command).all() else np.nan_to_num(fleet.command)
    aged = bool(ages.any())
    y, y_dot = fleet.flat_position, fleet.flat_velocity
    if aged:  # extrapolate every state to now with its broadcast command
        y = y + y_dot * ages[:, None] + 0.5 * cmd * (ages**2)[:, None]
        y_dot = y_dot + cmd * ages[:, None]
    heard = np.isfinite(y).all(axis=1) & np.isfinite(y_dot).all(axis=1) & ~fleet.landed
    heard &= np.isfinite(ages)
    silent = heard & (ages > s.silent_after_s)
    any_silent = bool(silent.any())
    mine, mine_dot = y[own], y_dot[own]  # the asking vehicles are never silent to themselves
    if any_silent:  # a ball around where it was last heard, not moving, growing
        y = np.where(silent[:, None], fleet.position, y)
        y_dot = np.where(silent[:, None], 0.0, y_dot)

    p = mine[:, None, :] - y[None]
    v = mine_dot[:, None, :] - y_dot[None]
    radius = keep_out_m  # an array only when ages or silence widen it pair by pair
    err_v = 0.0
    growth = 0.0
    if aged:
        # Row r knows only its own vehicle's commands: everyone else's may have moved since
        # their broadcast, including the other rows' vehicles of a batched (simulator) call.
        # A fresh state's broadcast was in force over its whole age (issue 12): no change.
        fresh = np.zeros(n, bool) if fleet.fresh is None else np.asarray(fleet.fresh, bool)
        lag_err = np.zeros((n, 2)) if fleet.lag_error is None else np.asarray(fleet.lag_error)
        change = np.where(fresh, 0.0, np.full((len(own), n), command_change_m_s2))
        change[np.arange(len(own)), own] = 0.0
        stale = np.where(silent, 0.0, ages)[None]
        err_j = np.where(silent[None], 0.0, change + delta)
        radius = radius + 0.5 * err_j * stale**2 + 0.5 * delta * (ages[own] ** 2)[:, None]
        err_v = err_j * stale + delta * ages[own][:, None]
        if fresh.any():  # the actuation estimates' residual lag, own vehicle and other
            mine_v = np.where(fresh[own], lag_err[own, 0], 0.0)[:, None]
            mine_p = np.where(fresh[own], lag_err[own, 1] + lag_err[own, 0] * ages[own], 0.0)
            theirs = fresh & ~silent
            other_v = np.where(theirs, lag_err[:, 0], 0.0)[None]
            other_p = np.where(theirs, lag_err[:, 1], 0.0)[None] + other_v * stale
            radius = radius + (mine_p[:, None] + other_p)
            err_v = err_v + (mine_v + other_v)
    growth_rate = 0.0
    if any_silent:
        reach, rate, accel = silent_reach(
            s, ages, np.linalg.norm(fleet.velocity, axis=1), np.linalg.norm(cmd, axis=1)
        )
        growth = np.where(silent, rate, 0.0)[None]
        growth_rate = np.where(silent, accel, 0.0)[None]
        radius = radius + np.where(silent, reach, 0.0)[None]

    dist = np.sqrt(np.einsum("knd,knd->kn", p, p))
    tiny = dist < 1e-9
    safe_dist = np.where(tiny, 1e-9, dist)
    normal = p / safe_dist[..., None]
    if tiny.any():  # coincident centres: separate along x, the lower index towards -x
        order = np.where(own[:, None] < np.arange(n)[None], -1.0, 1.0)
        normal[tiny] = 0.0
        normal[..., 0] = np.where(tiny, order, normal[..., 0])

    h = dist**2 - radius**2
    h_dot = 2.0 * np.einsum("knd,knd->kn", p, v) - 2.0 * safe_dist * err_v
    speed = np.sqrt(np.einsum("knd,knd->kn", v, v))
    rest = 2.0 * np.maximum(speed - err_v, 0.0) ** 2
    if any_silent:
        h_dot = h_dot - 2.0 * radius * growth
        rest = rest - 2.0 * growth**2 - 2.0 * radius * growth_rate
        rest = rest - 2.0 * safe_dist * np.where(silent, delta, 2.0 * delta)
    else:
        rest = rest - 4.0 * delta * safe_dist
    c = rest + (s.k1 + s.k2) * h_dot + s.k1 * s.k2 * h

    takes_all = silent | ~fleet.cooperative
    share = np.where(takes_all, 1.0, s.share)[None] if takes_all.any() else s.share
    bound = share * c / (2.0 * safe_dist)
    keeps_course = heard & ~silent & ~fleet.cooperative  # its broadcast acceleration is assumed
    if keeps_course.any():
        along = np.einsum("knd,nd->kn", normal, cmd)
        bound = bound - np.where(keeps_course[None], along, 0.0)

    not_self = own[:, None] != np.arange(n)[None]
    considered = heard[None] & not_self & (dist - (radius - keep_out_m) <= s.radius_m)
    return PairRows(normal, bound, considered, np.where(considered, h, np.inf), silent)


def silent_reach(
    settings: SafetySettings, ages: np.ndarray, speed: np.ndarray, command: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How far a silent vehicle may be from where it was last heard: (R, R', R''+), per vehicle.

    Its autopilot flies the last setpoint until COM_OF_LOSS_T (acceleration at most the
    broadcast command plus the disturbance bound, from the heard speed), then, when the
    failsafe stops it (Hold, Land), brakes at ``silent_brake_m_s2`` at least and stays, within
    ``silent_hold_m`` of its stop point (ramped in while it brakes). Never
    more than ``silent_speed_m_s`` times the age. R'' is kept only where positive: a shrinking
    growth rate only relaxes the barrier.
    """
    s = settings
    vmax = s.silent_speed_m_s
    linear = (vmax * ages, np.full_like(ages, vmax), np.zeros_like(ages))
    if not s.silent_stops:
        return linear
    t1, brake = s.silent_loss_timeout_s, s.silent_brake_m_s2
    push = np.minimum(command, vmax) + s.disturbance_m_s2
    v0 = np.minimum(speed, vmax)
    flying = np.minimum(ages, t1)
    reach = v0 * flying + 0.5 * push * flying**2
    rate = v0 + push * flying
    accel = np.where(ages < t1, push, 0.0)
    braking = np.maximum(ages - t1, 0.0)
    if (braking > 0).any():
        v1 = v0 + push * t1
        u = np.minimum(braking, v1 / brake)
        reach = reach + np.where(braking > 0, v1 * u - 0.5 * brake * u**2, 0.0)
        rate = np.where(braking > 0, np.maximum(v1 - brake * u, 0.0), rate)
        # Wandering about the stop point in wind, ramped in over the braking (or 0.5 s).
        ramp = np.maximum(v1 / brake, 0.5)
        reach = reach + s.silent_hold_m * np.minimum(braking / ramp, 1.0)
        rate = rate + np.where((braking > 0) & (braking < ramp), s.silent_hold_m / ramp, 0.0)
    bounded = reach <= linear[0]
    return (
        np.where(bounded, reach, linear[0]),
        np.where(bounded, rate, vmax),
        np.where(bounded, accel, 0.0),
    )
