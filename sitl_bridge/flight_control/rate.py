"""Body-rate PID → torque (numba kernel), the innermost loop, run at the physics rate.

Gains are angular-acceleration gains (see ``flight_control.params``) so that one set of numbers
means the same bandwidth on every axis; the inertia turns them into torque. The D term acts on
the measured rate (as PX4's), so a step in the rate setpoint does not kick the motors.

The interface is scalars in, tuples out: at 1 kHz × N vehicles, every array passed to a numba
function costs a reference-count round trip that outweighs this arithmetic.
"""

from __future__ import annotations

from numba import njit

from sitl_bridge.flight_control.params import COL_RATE_GAINS, COL_RATE_INT_LIM
from sitl_bridge.jit import JIT_INLINE


@njit(**JIT_INLINE)
def axis_rate_pid(error, rate_change, integral, saturation, kp, ki, kd, int_limit, dt):
    """(angular-acceleration demand, updated integral) of one axis.

    ``rate_change`` is the measured rate minus the last one (D on measurement). ``saturation``
    is +1/−1 when the mixer cut this axis' positive/negative torque last step: the integral
    then does not grow that way (anti-windup); it is always bounded by ``int_limit``.
    """
    accel = kp * error + integral - kd * rate_change / dt
    if not (saturation * error > 0.0):
        integral = min(max(integral + ki * error * dt, -int_limit), int_limit)
    return accel, integral


@njit(**JIT_INLINE)
def rate_control(rate, rate_sp, rate_change, integral, saturation, fp, inertia, dt):
    """Torque (τx, τy, τz) N m, body FLU, and the three updated integrals (rad/s²).

    Every vector argument is a 3-tuple (roll, pitch, yaw); ``fp`` is the vehicle's flight
    parameter row. Adds the ω × Jω feed-forward so the PID only sees the un-modelled part.
    """
    p, q, r = rate
    jxx, jyy, jzz = inertia
    g0, g1, g2 = COL_RATE_GAINS, COL_RATE_GAINS + 3, COL_RATE_GAINS + 6
    lim = COL_RATE_INT_LIM
    ax, i0 = axis_rate_pid(
        rate_sp[0] - p, rate_change[0], integral[0], saturation[0],
        fp[g0], fp[g0 + 1], fp[g0 + 2], fp[lim], dt,
    )  # fmt: skip
    ay, i1 = axis_rate_pid(
        rate_sp[1] - q, rate_change[1], integral[1], saturation[1],
        fp[g1], fp[g1 + 1], fp[g1 + 2], fp[lim + 1], dt,
    )  # fmt: skip
    az, i2 = axis_rate_pid(
        rate_sp[2] - r, rate_change[2], integral[2], saturation[2],
        fp[g2], fp[g2 + 1], fp[g2 + 2], fp[lim + 2], dt,
    )  # fmt: skip
    return (
        jxx * ax + q * r * (jzz - jyy),
        jyy * ay + r * p * (jxx - jzz),
        jzz * az + p * q * (jyy - jxx),
        i0,
        i1,
        i2,
    )
