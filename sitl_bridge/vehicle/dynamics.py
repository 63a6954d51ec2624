"""Rigid-body quadrotor physics as numba kernels: state derivative, RK4 step, ground contact.

State vector (17 float64): p (3, world ENU, m), v (3, world ENU, m/s), q (4, w x y z, body FLU →
world ENU), ω (3, body FLU, rad/s), Ω (4, rotor speeds, rad/s, motor order of ``params``).

    m v̇ = R [0, 0, T] − m g e3 + R F_drag,   F_drag = −(Σ Ω_i) diag(k_d, k_d, k_z) Rᵀ (v − wind)
    J ω̇ = τ − ω × Jω − ω × (J_r Ω_r e3) − J_r Ω̇_r e3,   Ω_r = Σ s_i Ω_i
    Ω̇_i = (Ω_cmd,i − Ω_i) / τ_m,   F_i = k_f Ω_i²,   τ_z(aero) = −κ Σ s_i F_i

The last torque term is the motors' reaction while they change rotor speed. It is not in the
paper's model, but with J_r = 8.8e-8 kg m² it is several times the aerodynamic yaw torque during a
yaw manoeuvre, and without it total angular momentum would not be conserved.
"""

from __future__ import annotations

import math

from numba import njit

from sitl_bridge.jit import JIT, JIT_INLINE
from sitl_bridge.rotation import rotation_matrix
from sitl_bridge.vehicle.params import (
    IDX_ARM_MOMENT,
    IDX_G,
    IDX_JR,
    IDX_JXX,
    IDX_JYY,
    IDX_JZZ,
    IDX_KAPPA,
    IDX_KD,
    IDX_KF,
    IDX_KZ,
    IDX_MASS,
    IDX_MU,
    IDX_TAU_M,
)

STATE_SIZE = 17
POS = 0
VEL = 3
QUAT = 6
RATE = 10
ROTOR = 13


@njit(**JIT_INLINE)
def yaw_of(qw, qx, qy, qz):
    """Heading (ZYX yaw) of a body → world quaternion, rad, counter-clockwise from world x."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@njit(**JIT_INLINE)
def rotor_thrust(omega, kf):
    """k_f Ω² with the sign of Ω (rotors never reverse here, but keep it odd and smooth)."""
    return kf * omega * abs(omega)


@njit(**JIT_INLINE)
def state_derivative(x, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, dx):
    """Write ẋ of state ``x`` into ``dx`` for rotor speed commands and wind (ENU, m/s).

    Inputs are scalars, not arrays: every array argument of a numba call costs a reference
    count round trip, which at this size is a third of the cost of the arithmetic.
    """
    vx, vy, vz = x[VEL], x[VEL + 1], x[VEL + 2]
    qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
    p, q, r = x[RATE], x[RATE + 1], x[RATE + 2]
    w0, w1, w2, w3 = x[ROTOR], x[ROTOR + 1], x[ROTOR + 2], x[ROTOR + 3]

    inv_norm = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_matrix(
        qw * inv_norm, qx * inv_norm, qy * inv_norm, qz * inv_norm
    )
    kf = vp[IDX_KF]
    f0 = rotor_thrust(w0, kf)
    f1 = rotor_thrust(w1, kf)
    f2 = rotor_thrust(w2, kf)
    f3 = rotor_thrust(w3, kf)
    thrust = f0 + f1 + f2 + f3

    # Rotor drag in body axes from the air-relative velocity.
    rx, ry, rz = vx - wind_x, vy - wind_y, vz - wind_z
    speed_sum = abs(w0) + abs(w1) + abs(w2) + abs(w3)
    kd = speed_sum * vp[IDX_KD]
    kz = speed_sum * vp[IDX_KZ]
    dbx = -kd * (r00 * rx + r10 * ry + r20 * rz)
    dby = -kd * (r01 * rx + r11 * ry + r21 * rz)
    dbz = -kz * (r02 * rx + r12 * ry + r22 * rz)

    inv_m = 1.0 / vp[IDX_MASS]
    dx[POS] = vx
    dx[POS + 1] = vy
    dx[POS + 2] = vz
    dx[VEL] = (r00 * dbx + r01 * dby + r02 * (dbz + thrust)) * inv_m
    dx[VEL + 1] = (r10 * dbx + r11 * dby + r12 * (dbz + thrust)) * inv_m
    dx[VEL + 2] = (r20 * dbx + r21 * dby + r22 * (dbz + thrust)) * inv_m - vp[IDX_G]

    dx[QUAT] = 0.5 * (-qx * p - qy * q - qz * r)
    dx[QUAT + 1] = 0.5 * (qw * p + qy * r - qz * q)
    dx[QUAT + 2] = 0.5 * (qw * q - qx * r + qz * p)
    dx[QUAT + 3] = 0.5 * (qw * r + qx * q - qy * p)

    inv_tau = 1.0 / vp[IDX_TAU_M]
    d0 = (cmd0 - w0) * inv_tau
    d1 = (cmd1 - w1) * inv_tau
    d2 = (cmd2 - w2) * inv_tau
    d3 = (cmd3 - w3) * inv_tau
    dx[ROTOR] = d0
    dx[ROTOR + 1] = d1
    dx[ROTOR + 2] = d2
    dx[ROTOR + 3] = d3

    _rate_derivative(x, f0, f1, f2, f3, d0, d1, d2, d3, vp, dx)


@njit(**JIT_INLINE)
def _rate_derivative(x, f0, f1, f2, f3, d0, d1, d2, d3, vp, dx):
    """Body rates' derivative: rotor torques, reaction of the rotors' spin-up, gyroscopics."""
    p, q, r = x[RATE], x[RATE + 1], x[RATE + 2]
    w0, w1, w2, w3 = x[ROTOR], x[ROTOR + 1], x[ROTOR + 2], x[ROTOR + 3]
    arm = vp[IDX_ARM_MOMENT]
    jr = vp[IDX_JR]
    h_rotor = jr * (w0 + w1 - w2 - w3)
    tau_x = arm * (-f0 + f1 + f2 - f3)
    tau_y = arm * (-f0 + f1 - f2 + f3)
    tau_z = -vp[IDX_KAPPA] * (f0 + f1 - f2 - f3) - jr * (d0 + d1 - d2 - d3)
    jxx, jyy, jzz = vp[IDX_JXX], vp[IDX_JYY], vp[IDX_JZZ]
    # ω × (Jω + h_rotor e3), the rigid-body and rotor gyroscopic couplings.
    lx, ly, lz = jxx * p, jyy * q, jzz * r + h_rotor
    dx[RATE] = (tau_x - (q * lz - r * ly)) / jxx
    dx[RATE + 1] = (tau_y - (r * lx - p * lz)) / jyy
    dx[RATE + 2] = (tau_z - (p * ly - q * lx)) / jzz


@njit(**JIT)
def rk4_step(x, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, h, k, tmp, acc):
    """Advance ``x`` by ``h`` s, rotor commands and wind held; k, tmp, acc: 17-float scratch.

    The quaternion is renormalised afterwards so that its drift never accumulates. (Loops run
    to the constant STATE_SIZE so that numba can unroll and vectorise them: 3x faster.)
    """
    state_derivative(x, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, k)
    for j in range(STATE_SIZE):
        acc[j] = k[j]
        tmp[j] = x[j] + 0.5 * h * k[j]
    state_derivative(tmp, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, k)
    for j in range(STATE_SIZE):
        acc[j] += 2.0 * k[j]
        tmp[j] = x[j] + 0.5 * h * k[j]
    state_derivative(tmp, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, k)
    for j in range(STATE_SIZE):
        acc[j] += 2.0 * k[j]
        tmp[j] = x[j] + h * k[j]
    state_derivative(tmp, cmd0, cmd1, cmd2, cmd3, wind_x, wind_y, wind_z, vp, k)
    sixth = h / 6.0
    for j in range(STATE_SIZE):
        x[j] += sixth * (acc[j] + k[j])
    inv_norm = 1.0 / math.sqrt(
        x[QUAT] ** 2 + x[QUAT + 1] ** 2 + x[QUAT + 2] ** 2 + x[QUAT + 3] ** 2
    )
    for j in range(QUAT, QUAT + 4):
        x[j] *= inv_norm


@njit(**JIT)
def vertical_thrust(x, vp):
    """World-z component of the rotor thrust of state ``x``, N."""
    kf = vp[IDX_KF]
    thrust = 0.0
    for j in range(4):
        thrust += rotor_thrust(x[ROTOR + j], kf)
    qx, qy = x[QUAT + 1], x[QUAT + 2]
    return thrust * (1.0 - 2.0 * (qx * qx + qy * qy))


@njit(**JIT)
def ground_contact(x, vp, h, x_before, y_before, vx_before, vy_before):
    """Keep ``x`` above the ground plane z = 0 after a step of ``h`` s; True while resting on it.

    Touching the ground clamps z, removes downward velocity and, while the thrust cannot lift the
    weight, levels the airframe (keeping its heading), stops its rotation and brakes horizontal
    motion with Coulomb friction on the net normal force. When friction can stop the slide it
    also held during the step (static friction), so the horizontal displacement is redone as a
    uniform stop from the speed before the step: a landed vehicle at idle in wind stays put.
    """
    if x[POS + 2] > 0.0:
        return False
    x[POS + 2] = 0.0
    if x[VEL + 2] < 0.0:
        x[VEL + 2] = 0.0
    weight = vp[IDX_MASS] * vp[IDX_G]
    lift = vertical_thrust(x, vp)
    if lift >= weight:
        return False
    yaw = yaw_of(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3])
    x[QUAT] = math.cos(0.5 * yaw)
    x[QUAT + 1] = 0.0
    x[QUAT + 2] = 0.0
    x[QUAT + 3] = math.sin(0.5 * yaw)
    x[RATE] = 0.0
    x[RATE + 1] = 0.0
    x[RATE + 2] = 0.0
    x[VEL + 2] = 0.0
    speed = math.sqrt(x[VEL] ** 2 + x[VEL + 1] ** 2)
    braking = vp[IDX_MU] * (weight - lift) / vp[IDX_MASS] * h
    if speed <= braking:
        x[POS] = x_before + 0.5 * vx_before * h
        x[POS + 1] = y_before + 0.5 * vy_before * h
        x[VEL] = 0.0
        x[VEL + 1] = 0.0
    else:
        scale = (speed - braking) / speed
        x[VEL] *= scale
        x[VEL + 1] *= scale
    return True
