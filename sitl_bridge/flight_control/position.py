"""PX4-like position → velocity → acceleration → thrust-vector control (numba kernels, ENU).

Setpoint row layout (11 float64, world ENU): position (0:3), velocity (3:6), acceleration (6:9),
yaw (9), yaw rate (10); NaN = not set, as PX4 turns SET_POSITION_TARGET ignore bits into NaN.
Per axis: a finite position is tracked with the velocity as feed-forward; otherwise a finite
velocity is tracked; the velocity PID's output plus the acceleration feed-forward is the
acceleration setpoint; an axis with only an acceleration passes it straight through.

Thrust is normalised: 1 = all motors at full thrust; ``thr_hover`` produces 1 g.
"""

from __future__ import annotations

import math

from numba import njit

from sitl_bridge.flight_control.params import (
    COL_THR_MAX,
    COL_THR_MIN,
    COL_XY_P,
    COL_XY_VEL_D,
    COL_XY_VEL_I,
    COL_XY_VEL_MAX,
    COL_XY_VEL_P,
    COL_Z_P,
    COL_Z_VEL_D,
    COL_Z_VEL_I,
    COL_Z_VEL_MAX_DOWN,
    COL_Z_VEL_MAX_UP,
    COL_Z_VEL_P,
)
from sitl_bridge.jit import JIT

SP_POS = 0
SP_VEL = 3
SP_ACC = 6
SP_YAW = 9
SP_YAW_RATE = 10
SETPOINT_SIZE = 11

_MAX_TILT_RAD = math.radians(89.0)


@njit(**JIT)
def setpoint_is_complete(sp):
    """True when every axis has a position, velocity or acceleration (PX4's validity check)."""
    for axis in range(3):
        if not (
            math.isfinite(sp[SP_POS + axis])
            or math.isfinite(sp[SP_VEL + axis])
            or math.isfinite(sp[SP_ACC + axis])
        ):
            return False
    return True


@njit(**JIT)
def _velocity_setpoint(pos_sp, vel_ff, pos, gain):
    """Velocity demanded on one axis: P on position plus feed-forward, or the velocity, or NaN."""
    if math.isfinite(pos_sp):
        return gain * (pos_sp - pos) + (vel_ff if math.isfinite(vel_ff) else 0.0)
    return vel_ff


@njit(**JIT)
def _finite_or_zero(value):
    return value if math.isfinite(value) else 0.0


@njit(**JIT)
def acceleration_to_thrust(ax, ay, az, hover, thr_min, thr_max, tilt_max, g):
    """Normalised thrust vector (world ENU) that produces acceleration (ax, ay, az).

    The thrust direction is that of (ax, ay, az + g), tilted at most ``tilt_max`` from vertical;
    its vertical component carries az exactly (so the collective is the hover thrust scaled by
    (az + g)/g over the tilt cosine). In saturation the vertical component has priority: the
    horizontal part only gets what ``thr_max`` leaves. The collective never drops below
    ``thr_min``, and the thrust never points down.
    """
    scale = hover / g
    tx = ax * scale
    ty = ay * scale
    tz = max((az + g) * scale, thr_min * math.cos(tilt_max))
    if tz >= thr_max:
        tz = thr_max
        horizontal_max = 0.0
    else:
        tilt = min(tilt_max, _MAX_TILT_RAD)
        horizontal_max = min(tz * math.tan(tilt), math.sqrt(thr_max * thr_max - tz * tz))
    horizontal = math.sqrt(tx * tx + ty * ty)
    if horizontal > horizontal_max:
        shrink = horizontal_max / horizontal
        tx *= shrink
        ty *= shrink
    magnitude = math.sqrt(tx * tx + ty * ty + tz * tz)
    if magnitude < thr_min:
        grow = thr_min / magnitude
        tx *= grow
        ty *= grow
        tz *= grow
    return tx, ty, tz


@njit(**JIT)
def _limited_velocity_setpoint(sp, pos, fp):
    """The velocity setpoint from the position error (or as given), within PX4's limits:
    horizontal speed MPC_XY_VEL_MAX (by norm when both axes are set), MPC_Z_VEL_MAX_UP/DN."""
    vsx = _velocity_setpoint(sp[SP_POS], sp[SP_VEL], pos[0], fp[COL_XY_P])
    vsy = _velocity_setpoint(sp[SP_POS + 1], sp[SP_VEL + 1], pos[1], fp[COL_XY_P])
    vsz = _velocity_setpoint(sp[SP_POS + 2], sp[SP_VEL + 2], pos[2], fp[COL_Z_P])
    vxy_max = fp[COL_XY_VEL_MAX]
    if math.isfinite(vsx) and math.isfinite(vsy):
        speed = math.sqrt(vsx * vsx + vsy * vsy)
        if speed > vxy_max:
            vsx *= vxy_max / speed
            vsy *= vxy_max / speed
    else:
        if math.isfinite(vsx):
            vsx = min(max(vsx, -vxy_max), vxy_max)
        if math.isfinite(vsy):
            vsy = min(max(vsy, -vxy_max), vxy_max)
    if math.isfinite(vsz):
        vsz = min(max(vsz, -fp[COL_Z_VEL_MAX_DOWN]), fp[COL_Z_VEL_MAX_UP])
    return vsx, vsy, vsz


@njit(**JIT)
def position_velocity_control(sp, pos, vel, acc_meas, fp, vel_int, g, dt, hover, tilt_max):
    """One 100 Hz update of the PX4-like cascade; returns the normalised thrust vector (ENU).

    ``hover`` and ``tilt_max`` are the hover thrust and tilt limit of the take-off state
    (MPC_THR_HOVER and MPC_TILTMAX_LND below flight, the estimate and MPC_TILTMAX_AIR in it).

    ``sp`` must be complete (see :func:`setpoint_is_complete`). ``acc_meas`` is the low-passed
    measured acceleration (PX4 differentiates velocity on the measurement, never the error).
    ``vel_int`` (3, acceleration units) is updated in place with anti-windup: frozen on axes
    without a velocity setpoint; vertically frozen while the thrust saturates in the direction
    of the error and bounded by g (as PX4); horizontally by back-calculation from the part of
    the demand that the tilt/thrust limits cut off.
    """
    vsx, vsy, vsz = _limited_velocity_setpoint(sp, pos, fp)
    kp_xy, kd_xy = fp[COL_XY_VEL_P], fp[COL_XY_VEL_D]
    ex = vsx - vel[0] if math.isfinite(vsx) else 0.0
    ey = vsy - vel[1] if math.isfinite(vsy) else 0.0
    ez = vsz - vel[2] if math.isfinite(vsz) else 0.0
    ax = _finite_or_zero(sp[SP_ACC])
    ay = _finite_or_zero(sp[SP_ACC + 1])
    az = _finite_or_zero(sp[SP_ACC + 2])
    if math.isfinite(vsx):
        ax += kp_xy * ex + vel_int[0] - kd_xy * acc_meas[0]
    if math.isfinite(vsy):
        ay += kp_xy * ey + vel_int[1] - kd_xy * acc_meas[1]
    if math.isfinite(vsz):
        az += fp[COL_Z_VEL_P] * ez + vel_int[2] - fp[COL_Z_VEL_D] * acc_meas[2]

    tx, ty, tz = acceleration_to_thrust(
        ax, ay, az, hover, fp[COL_THR_MIN], fp[COL_THR_MAX], tilt_max, g
    )

    # Anti-windup against the acceleration the limited thrust actually delivers.
    to_acc = g / hover
    cut_x = ax - tx * to_acc
    cut_y = ay - ty * to_acc
    cut_z = az - (tz * to_acc - g)
    back_gain = 2.0 / kp_xy if kp_xy > 0.0 else 0.0
    ki_xy = fp[COL_XY_VEL_I]
    if math.isfinite(vsx):
        vel_int[0] = min(max(vel_int[0] + ki_xy * (ex - back_gain * cut_x) * dt, -g), g)
    if math.isfinite(vsy):
        vel_int[1] = min(max(vel_int[1] + ki_xy * (ey - back_gain * cut_y) * dt, -g), g)
    if math.isfinite(vsz) and not (cut_z * ez > 0.0 and abs(cut_z) > 1e-6):
        vel_int[2] = min(max(vel_int[2] + fp[COL_Z_VEL_I] * ez * dt, -g), g)
    return tx, ty, tz
