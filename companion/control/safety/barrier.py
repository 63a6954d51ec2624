"""Second-order barrier constraints between each controlled vehicle and every vehicle it hears.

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

from dataclasses import dataclass

import numpy as np

from companion.control.safety.rows_kernel import pair_kernel
from companion.control.safety.settings import SafetySettings


@dataclass(frozen=True)
class PairRows:
    """Constraint rows of every (own vehicle, other vehicle) pair, shaped (k, N, ...)."""

    normal: np.ndarray
    """(k, N, 3) unit vector from the other's centre to this vehicle's."""
    bound: np.ndarray
    """(k, N) b of ``-normal . u <= b``: minus the acceleration this vehicle owes along normal."""
    considered: np.ndarray
    """(k, N) bool: the pair is in the problem (heard, not landed, within the radius, not self)."""
    h: np.ndarray
    """(k, N) barrier value |y|^2 - R^2, m^2 (inf where not considered)."""
    silent: np.ndarray
    """(N,) bool: vehicles treated as silent obstacles this step."""


@dataclass(frozen=True)
class Fleet:
    """What the rows are built from, every vehicle in config order."""

    flat_position: np.ndarray
    """(N, 3) y = p + T v as last heard."""
    flat_velocity: np.ndarray
    """(N, 3) y' = v + T a as last heard."""
    position: np.ndarray
    """(N, 3) p as last heard (centre of a silent vehicle's ball)."""
    velocity: np.ndarray
    """(N, 3) v as last heard (how fast a silent vehicle's ball starts growing)."""
    command: np.ndarray
    """(N, 3) last broadcast commands (y'' of each vehicle while its state ages)."""
    ages: np.ndarray
    """(N,) age of each state, s."""
    landed: np.ndarray
    """(N,) bool: declared landed, no longer an obstacle."""
    cooperative: np.ndarray
    """(N,) bool: runs this filter (takes its share of every pair)."""
    fresh: np.ndarray | None = None
    """(N,) bool: state stamped at the model's previous update with the command in force since
    (a broadcast within its hold, the model's history of it complete): predicted from then, it
    is extrapolated exactly, only the disturbance is uncertain (docs/safety.md, section 2).
    None: no vehicle is."""
    lag_error: np.ndarray | None = None
    """(N, 2) for fresh vehicles, what the model's estimate of their actual acceleration may
    still be off by, as errors of y' (m/s) and y (m) at the stamp; zeros elsewhere."""


def pair_rows(
    settings: SafetySettings,
    keep_out_m: float,
    command_change_m_s2: float,
    own: np.ndarray,
    fleet: Fleet,
) -> PairRows:
    """All rows at once, over own vehicles and others (compiled: :mod:`.rows_kernel`).

    Heard states are extrapolated over their age with their broadcast commands; how far the true
    acceleration may have moved from the broadcast meanwhile (``command_change_m_s2``, zero for
    the own vehicles, whose commands are known, and for fresh states, whose broadcast was in
    force all along) widens the keep-out radius and the velocity bound.
    """
    normal, bound, considered, h, silent = pair_kernel(
        np.asarray(own, dtype=np.int64),
        *fleet_arrays(fleet),
        kernel_parameters(settings, keep_out_m, command_change_m_s2),
    )
    return PairRows(normal, bound, considered, h, silent)


def kernel_parameters(settings: SafetySettings, keep_out_m: float, change: float) -> np.ndarray:
    """The parameter vector of :func:`.rows_kernel.pair_kernel` (built once per filter)."""
    s = settings
    return np.array(
        [
            keep_out_m,
            change,
            s.disturbance_m_s2,
            s.silent_after_s,
            s.radius_m,
            s.k1,
            s.k2,
            s.share,
            s.silent_speed_m_s,
            1.0 if s.silent_stops else 0.0,
            s.silent_loss_timeout_s,
            s.silent_brake_m_s2,
            s.silent_hold_m,
            s.disturbance_m_s2,
        ],
        dtype=float,
    )


def fleet_arrays(fleet: Fleet) -> tuple[np.ndarray, ...]:
    """The kernel's view of ``fleet``: contiguous float and bool arrays, in field order."""
    f = fleet
    n = len(f.ages)
    fresh = np.zeros(n, dtype=np.bool_) if f.fresh is None else f.fresh
    lag_error = np.zeros((n, 2)) if f.lag_error is None else f.lag_error
    return (
        *(
            np.ascontiguousarray(a, dtype=float)
            for a in (f.flat_position, f.flat_velocity, f.position, f.velocity, f.command, f.ages)
        ),
        np.ascontiguousarray(f.landed, dtype=np.bool_),
        np.ascontiguousarray(f.cooperative, dtype=np.bool_),
        np.ascontiguousarray(fresh, dtype=np.bool_),
        np.ascontiguousarray(lag_error, dtype=float),
    )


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
