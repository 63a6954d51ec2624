"""Quad-X mixer (numba kernel): collective thrust + body torques → per-motor thrust → rotor speed.

Motor order, positions and spin follow PX4's quad-X (body FLU, a = l/√2, seen from above):

    motor  position (x, y)   spin    thrust contribution to  τx = a·(−F0 + F1 + F2 − F3)
    0      front-right ( a, −a)  CCW                         τy = a·(−F0 + F1 − F2 + F3)
    1      rear-left   (−a,  a)  CCW                         τz = −κ·( F0 + F1 − F2 − F3)
    2      front-left  ( a,  a)  CW
    3      rear-right  (−a, −a)  CW

(τx > 0 lifts the left side, τy > 0 lowers the nose, τz > 0 yaws counter-clockwise seen from
above, as the right-hand rule about FLU axes says.) The same layout is hard-coded in
``vehicle.dynamics`` and listed in ``vehicle.params``.

Saturation priority: roll and pitch first (their differential is scaled down only if it cannot
fit between the motor limits at all), then the collective is shifted so that they fit, and yaw
gets whatever room is left: a quadrotor that loses heading is fine, one that loses attitude is not.
"""

from __future__ import annotations

import math

from numba import njit

from sitl_bridge.jit import JIT_INLINE


@njit(**JIT_INLINE)
def _yaw_share(level, yaw, f_min, f_max, share):
    """min(share, largest k ∈ [0, 1] with level + k·yaw inside [f_min, f_max])."""
    if level + yaw > f_max:
        return max(0.0, min(share, (f_max - level) / yaw))
    if level + yaw < f_min:
        return max(0.0, min(share, (f_min - level) / yaw))
    return share


@njit(**JIT_INLINE)
def mix_quad_x(collective, tau_x, tau_y, tau_z, f_min, f_max, arm, kappa):
    """Per-motor thrusts (F0, F1, F2, F3) N, then saturation signs (roll, pitch, yaw).

    A saturation sign is that of the torque that had to be cut, 0 when the axis was delivered in
    full; the rate controller uses it for anti-windup. Scalars in, tuple out (see ``rate``).
    """
    dr = tau_x / (4.0 * arm)
    dp = tau_y / (4.0 * arm)
    dy = tau_z / (4.0 * kappa)
    rp0, rp1, rp2, rp3 = -dr - dp, dr + dp, dr - dp, -dr + dp
    rp_hi = max(max(rp0, rp1), max(rp2, rp3))
    rp_lo = min(min(rp0, rp1), min(rp2, rp3))
    span = f_max - f_min
    sat_roll = 0.0
    sat_pitch = 0.0
    if rp_hi - rp_lo > span:
        shrink = span / (rp_hi - rp_lo)
        rp0, rp1, rp2, rp3 = rp0 * shrink, rp1 * shrink, rp2 * shrink, rp3 * shrink
        rp_hi *= shrink
        rp_lo *= shrink
        sat_roll = math.copysign(1.0, tau_x) if tau_x != 0.0 else 0.0
        sat_pitch = math.copysign(1.0, tau_y) if tau_y != 0.0 else 0.0
    base = min(max(0.25 * collective, f_min - rp_lo), f_max - rp_hi)

    # Largest share of the yaw differential that keeps every motor inside its limits.
    share = _yaw_share(base + rp0, -dy, f_min, f_max, 1.0)
    share = _yaw_share(base + rp1, -dy, f_min, f_max, share)
    share = _yaw_share(base + rp2, dy, f_min, f_max, share)
    share = _yaw_share(base + rp3, dy, f_min, f_max, share)
    sat_yaw = math.copysign(1.0, tau_z) if share < 1.0 else 0.0
    yaw = share * dy
    return (
        min(max(base + rp0 - yaw, f_min), f_max),
        min(max(base + rp1 - yaw, f_min), f_max),
        min(max(base + rp2 + yaw, f_min), f_max),
        min(max(base + rp3 + yaw, f_min), f_max),
        sat_roll,
        sat_pitch,
        sat_yaw,
    )


@njit(**JIT_INLINE)
def rotor_speed_for_thrust(force, kf):
    """Rotor speed command Ω = √(F / k_f), rad/s."""
    return math.sqrt(max(force, 0.0) / kf)
