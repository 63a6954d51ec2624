"""PX4-like attitude control (numba kernels): thrust + yaw → attitude setpoint → body rates.

Frames: quaternions (w, x, y, z) rotate body FLU into world ENU; yaw is counter-clockwise from
world x (east). Rates are body FLU, rad/s.
"""

from __future__ import annotations

import math

from numba import njit

from sitl_bridge.flight_control.params import (
    COL_ROLL_P,
    COL_ROLL_RATE_MAX,
    COL_YAW_P,
    COL_YAW_WEIGHT,
)
from sitl_bridge.jit import JIT
from sitl_bridge.rotation import rotation_matrix


@njit(**JIT)
def quat_multiply(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a ⊗ b of (w, x, y, z) quaternions given as scalars."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(**JIT)
def quat_from_matrix(m00, m01, m02, m10, m11, m12, m20, m21, m22):
    """Unit quaternion (w ≥ 0) of a rotation matrix, branching on the largest diagonal term."""
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    if w < 0.0:
        return -w, -x, -y, -z
    return w, x, y, z


@njit(**JIT)
def thrust_to_attitude(tx, ty, tz, yaw):
    """Attitude whose body z is along the thrust vector (ENU) and whose heading is ``yaw``.

    z_B = t/|t|, y_C = (−sin ψ, cos ψ, 0) (the left axis of a level frame with heading ψ),
    x_B = normalize(y_C × z_B), y_B = z_B × x_B. y_C ∥ z_B (a 90° tilt) cannot be reached under
    the tilt limit; should it happen, the heading is dropped in favour of any valid frame.
    """
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if norm < 1e-9:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = tx / norm, ty / norm, tz / norm
    cx, cy = -math.sin(yaw), math.cos(yaw)
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx
    xnorm = math.sqrt(xx * xx + xy * xy + xz * xz)
    if xnorm < 1e-6:
        xx, xy, xz = zz, 0.0, -zx  # (0, 1, 0) × z_B
        xnorm = math.sqrt(xx * xx + xz * xz)
    xx, xy, xz = xx / xnorm, xy / xnorm, xz / xnorm
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return quat_from_matrix(xx, yx, zx, xy, yy, zy, xz, yz, zz)


@njit(**JIT)
def attitude_control(q, qd, yaw_rate_ff, fp):
    """Body-rate setpoint (rad/s, FLU) that drives attitude ``q`` to ``qd`` (arrays of 4).

    First the thrust axis is aligned (shortest rotation of body z onto the desired body z), then
    only a ``MC_YAW_WEIGHT`` share of the remaining heading error is added, as PX4 does: the
    weak yaw axis of a quadrotor must not tilt the thrust away from where the position loop
    wants it. The error is 2·sign(q_e,w)·q_e,xyz of q_e = q⁻¹ ⊗ q_target times the P gains (the
    yaw gain divided by the weight so that small yaw errors see MC_YAW_P). The world-z yaw-rate
    feed-forward is added in body axes; each axis is then limited by MC_*RATE_MAX.
    """
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    dw, dx, dy, dz = qd[0], qd[1], qd[2], qd[3]
    r = rotation_matrix(qw, qx, qy, qz)
    rd = rotation_matrix(dw, dx, dy, dz)
    ezx, ezy, ezz = r[2], r[5], r[8]
    edx, edy, edz = rd[2], rd[5], rd[8]
    cos_tilt_err = ezx * edx + ezy * edy + ezz * edz
    if cos_tilt_err > -0.9999:
        # Half-angle quaternion (1 + cos θ, u × v), normalised, rotates u onto v.
        aw = 1.0 + cos_tilt_err
        ax, ay, az = ezy * edz - ezz * edy, ezz * edx - ezx * edz, ezx * edy - ezy * edx
        an = math.sqrt(aw * aw + ax * ax + ay * ay + az * az)
        rw, rx, ry, rz = quat_multiply(aw / an, ax / an, ay / an, az / an, qw, qx, qy, qz)
    else:
        rw, rx, ry, rz = dw, dx, dy, dz
    # Remaining rotation about the reduced target's own z axis: the heading error.
    mw, _, _, mz = quat_multiply(rw, -rx, -ry, -rz, dw, dx, dy, dz)
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = min(mw, 1.0)
    mz = min(max(mz, -1.0), 1.0)
    weight = min(max(fp[COL_YAW_WEIGHT], 0.0), 1.0)
    tw, tx, ty, tz = quat_multiply(
        rw, rx, ry, rz, math.cos(weight * math.acos(mw)), 0.0, 0.0, math.sin(weight * math.asin(mz))
    )
    ew, ex, ey, ez = quat_multiply(qw, -qx, -qy, -qz, tw, tx, ty, tz)
    sign = 2.0 if ew >= 0.0 else -2.0
    yaw_gain = fp[COL_YAW_P] / weight if weight > 1e-4 else fp[COL_YAW_P]
    p_sp = sign * ex * fp[COL_ROLL_P] + r[6] * yaw_rate_ff
    q_sp = sign * ey * fp[COL_ROLL_P + 1] + r[7] * yaw_rate_ff
    r_sp = sign * ez * yaw_gain + r[8] * yaw_rate_ff
    p_max = fp[COL_ROLL_RATE_MAX]
    q_max = fp[COL_ROLL_RATE_MAX + 1]
    r_max = fp[COL_ROLL_RATE_MAX + 2]
    return (
        min(max(p_sp, -p_max), p_max),
        min(max(q_sp, -q_max), q_max),
        min(max(r_sp, -r_max), r_max),
    )
