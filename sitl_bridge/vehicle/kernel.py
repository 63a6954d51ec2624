"""The fleet kernel: one numba call advances every vehicle's controller and rigid body.

Layout of the per-vehicle controller state (``C_*``) and output (``O_*``) columns, the loops
(:func:`_outer_loop`, :func:`_attitude_loop`, :func:`_inner_loop`) and :func:`fleet_step`.
:class:`sitl_bridge.vehicle.plant.SixDofPlant` owns the arrays and is the interface to use;
loop rates and setpoint semantics are described there.
"""

from __future__ import annotations

import math
import os
import sys

from numba import njit
from numba.core.dispatcher import Dispatcher

from sitl_bridge import jit, rotation
from sitl_bridge.flight_control import attitude, mixer, position, rate
from sitl_bridge.flight_control import params as flight_params
from sitl_bridge.flight_control.attitude import attitude_control, thrust_to_attitude
from sitl_bridge.flight_control.mixer import mix_quad_x, rotor_speed_for_thrust
from sitl_bridge.flight_control.params import (
    COL_HOVER_ESTIMATE,
    COL_IDLE_THRUST,
    COL_TAKEOFF_RAMP,
    COL_THR_HOVER,
    COL_TILT_MAX,
    COL_TILT_MAX_LAND,
    COL_VEL_DERIV_CUTOFF,
)
from sitl_bridge.flight_control.position import (
    SETPOINT_SIZE,
    SP_ACC,
    SP_POS,
    SP_VEL,
    SP_YAW,
    SP_YAW_RATE,
    position_velocity_control,
    setpoint_is_complete,
)
from sitl_bridge.flight_control.rate import rate_control
from sitl_bridge.jit import JIT, JIT_INLINE
from sitl_bridge.vehicle import dynamics
from sitl_bridge.vehicle import params as vehicle_params
from sitl_bridge.vehicle.dynamics import (
    POS,
    QUAT,
    RATE,
    ROTOR,
    VEL,
    ground_contact,
    rk4_step,
    rotation_matrix,
    rotor_thrust,
    yaw_of,
)
from sitl_bridge.vehicle.params import (
    IDX_ARM_MOMENT,
    IDX_F_MAX,
    IDX_G,
    IDX_JXX,
    IDX_KAPPA,
    IDX_KF,
)

# Controller state columns (per vehicle).
C_VEL_INT = 0  # 3: velocity-loop integrators, m/s²
C_RATE_INT = 3  # 3: rate-loop integrators, rad/s²
C_ACC_FILT = 6  # 3: low-passed measured acceleration, m/s²
C_VEL_PREV = 9  # 3: velocity at the last outer update
C_RATE_PREV = 12  # 3: body rate at the last physics step
C_HOLD_POS = 15  # 3: captured hold position
C_HOLD_VALID = 18
C_YAW_SP = 19  # internal yaw setpoint (rate integration or hold)
C_YAW_MODE = 20  # 0 none, 1 given yaw, 2 integrating yaw rate, 3 holding heading
C_Q_SP = 21  # 4: attitude setpoint
C_COLLECTIVE = 25  # collective thrust setpoint, N
C_YAW_FF = 26  # yaw-rate feed-forward, rad/s (world z)
C_RATE_SP = 27  # 3: body-rate setpoint
C_SAT = 30  # 3: mixer saturation signs (roll, pitch, yaw)
C_OMEGA_CMD = 33  # 4: rotor speed commands, rad/s
C_HAVE_VEL_PREV = 37
C_RESOLVED_SP = 38  # 11: setpoint after hold resolution
C_TAKEOFF = C_RESOLVED_SP + SETPOINT_SIZE  # PX4's take-off state: 0 ready, 1 ramp, 2 flight
C_TAKEOFF_RAMP = C_TAKEOFF + 1  # progress of the take-off ramp, 0..1
CTRL_SIZE = C_TAKEOFF_RAMP + 1

# Output columns (per vehicle), refreshed at the end of every call.
O_ACC = 0  # 3: world acceleration over the last physics step
O_THRUST = 3
O_MOTOR = 4  # 4
O_YAW = 8
O_YAW_RATE = 9
O_TILT = 10
OUT_SIZE = 11

_YAW_LEAD_MAX = 0.5
_READY, _RAMP, _FLIGHT = 0.0, 1.0, 2.0
_LANDED_SPEED = 0.1


@njit(**JIT)
def _wrap(angle):
    return math.atan2(math.sin(angle), math.cos(angle))


@njit(**JIT)
def _reset_controller(x, c):
    """Forget integrators, filters and captured holds; aim at the current attitude, zero thrust."""
    for j in range(CTRL_SIZE):
        c[j] = 0.0
    for j in range(4):
        c[C_Q_SP + j] = x[QUAT + j]


@njit(**JIT)
def _resolve_yaw(sp, c, yaw_now, dt):
    """(yaw setpoint, world yaw-rate feed-forward) from the yaw/yaw-rate fields (module doc)."""
    yaw, yaw_rate = sp[SP_YAW], sp[SP_YAW_RATE]
    if math.isfinite(yaw):
        c[C_YAW_MODE] = 1.0
        return yaw, (yaw_rate if math.isfinite(yaw_rate) else 0.0)
    if math.isfinite(yaw_rate):
        if c[C_YAW_MODE] != 2.0:
            c[C_YAW_MODE] = 2.0
            c[C_YAW_SP] = yaw_now
        lead = _wrap(c[C_YAW_SP] + yaw_rate * dt - yaw_now)
        c[C_YAW_SP] = yaw_now + min(max(lead, -_YAW_LEAD_MAX), _YAW_LEAD_MAX)
        return c[C_YAW_SP], yaw_rate
    if c[C_YAW_MODE] != 3.0:
        c[C_YAW_MODE] = 3.0
        c[C_YAW_SP] = yaw_now
    return c[C_YAW_SP], 0.0


@njit(**JIT)
def _takeoff_state(c, sp, z, landed, fp, dt):
    """PX4's take-off handling (mc_pos_control's Takeoff): on the ground the setpoint is replaced
    by zero thrust until it asks to go up (a position above, an upward velocity or acceleration);
    then MPC_TKO_RAMP_T of ramp (MPC_THR_HOVER, MPC_TILTMAX_LND), then flight until landed.
    A vehicle found in the air without a state (a controller reset in flight) is flying."""
    state = c[C_TAKEOFF]
    if state == _FLIGHT and landed:
        state = _READY
    elif state == _READY and not landed:
        state = _FLIGHT
    if state == _READY:
        up_pos = math.isfinite(sp[SP_POS + 2]) and sp[SP_POS + 2] > z
        up_vel = math.isfinite(sp[SP_VEL + 2]) and sp[SP_VEL + 2] > 0.0
        up_acc = math.isfinite(sp[SP_ACC + 2]) and sp[SP_ACC + 2] > 0.0
        if up_pos or up_vel or up_acc:
            state = _RAMP
            c[C_TAKEOFF_RAMP] = 0.0
    if state == _RAMP:
        ramp = fp[COL_TAKEOFF_RAMP]
        c[C_TAKEOFF_RAMP] = 1.0 if ramp <= dt else c[C_TAKEOFF_RAMP] + dt / ramp
        if c[C_TAKEOFF_RAMP] >= 1.0:
            state = _FLIGHT
    c[C_TAKEOFF] = state
    return state


@njit(**JIT)
def _outer_loop(x, c, sp, fp, vp, landed, dt):
    """100 Hz: setpoint resolution, position/velocity control, thrust vector → attitude setpoint."""
    g = vp[IDX_G]
    yaw_now = yaw_of(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3])
    resolved = c[C_RESOLVED_SP : C_RESOLVED_SP + SETPOINT_SIZE]
    if setpoint_is_complete(sp):
        c[C_HOLD_VALID] = 0.0
        for j in range(SETPOINT_SIZE):
            resolved[j] = sp[j]
    else:
        if c[C_HOLD_VALID] == 0.0:
            c[C_HOLD_VALID] = 1.0
            for j in range(3):
                c[C_HOLD_POS + j] = x[POS + j]
        for j in range(SETPOINT_SIZE):
            resolved[j] = math.nan
        for j in range(3):
            resolved[j] = c[C_HOLD_POS + j]
    yaw_sp, yaw_ff = _resolve_yaw(sp, c, yaw_now, dt)

    alpha = dt / (dt + 1.0 / (2.0 * math.pi * fp[COL_VEL_DERIV_CUTOFF]))
    for j in range(3):
        if c[C_HAVE_VEL_PREV] != 0.0:
            raw = (x[VEL + j] - c[C_VEL_PREV + j]) / dt
            c[C_ACC_FILT + j] += alpha * (raw - c[C_ACC_FILT + j])
        c[C_VEL_PREV + j] = x[VEL + j]
    c[C_HAVE_VEL_PREV] = 1.0

    vel_int = c[C_VEL_INT : C_VEL_INT + 3]
    state = _takeoff_state(c, resolved, x[POS + 2], landed, fp, dt)
    if state == _READY:
        for j in range(3):
            vel_int[j] = 0.0
    flying = state == _FLIGHT
    tx, ty, tz = position_velocity_control(
        resolved,
        x[POS : POS + 3],
        x[VEL : VEL + 3],
        c[C_ACC_FILT : C_ACC_FILT + 3],
        fp,
        vel_int,
        g,
        dt,
        fp[COL_HOVER_ESTIMATE] if flying else fp[COL_THR_HOVER],
        fp[COL_TILT_MAX] if flying else fp[COL_TILT_MAX_LAND],
    )
    if state == _READY:
        tx, ty, tz = 0.0, 0.0, 0.0  # PX4's zero-thrust setpoint until a take-off is asked for
    qw, qx, qy, qz = thrust_to_attitude(tx, ty, tz, yaw_sp)
    c[C_Q_SP] = qw
    c[C_Q_SP + 1] = qx
    c[C_Q_SP + 2] = qy
    c[C_Q_SP + 3] = qz
    c[C_COLLECTIVE] = math.sqrt(tx * tx + ty * ty + tz * tz) * 4.0 * vp[IDX_F_MAX]
    c[C_YAW_FF] = yaw_ff


@njit(**JIT)
def _attitude_loop(x, c, fp):
    """250 Hz: attitude setpoint → body-rate setpoint."""
    p_sp, q_sp, r_sp = attitude_control(x[QUAT : QUAT + 4], c[C_Q_SP : C_Q_SP + 4], c[C_YAW_FF], fp)
    c[C_RATE_SP] = p_sp
    c[C_RATE_SP + 1] = q_sp
    c[C_RATE_SP + 2] = r_sp


@njit(**JIT)
def _inner_loop(x, c, fp, vp, landed, h):
    """Physics rate: rate PID → mixer → rotor-speed commands (scalar core, see ``rate``)."""
    if landed:
        for j in range(3):
            c[C_RATE_INT + j] = 0.0
    p, q, r = x[RATE], x[RATE + 1], x[RATE + 2]
    tau_x, tau_y, tau_z, i0, i1, i2 = rate_control(
        (p, q, r),
        (c[C_RATE_SP], c[C_RATE_SP + 1], c[C_RATE_SP + 2]),
        (p - c[C_RATE_PREV], q - c[C_RATE_PREV + 1], r - c[C_RATE_PREV + 2]),
        (c[C_RATE_INT], c[C_RATE_INT + 1], c[C_RATE_INT + 2]),
        (c[C_SAT], c[C_SAT + 1], c[C_SAT + 2]),
        fp,
        (vp[IDX_JXX], vp[IDX_JXX + 1], vp[IDX_JXX + 2]),
        h,
    )
    c[C_RATE_INT] = i0
    c[C_RATE_INT + 1] = i1
    c[C_RATE_INT + 2] = i2
    c[C_RATE_PREV] = p
    c[C_RATE_PREV + 1] = q
    c[C_RATE_PREV + 2] = r
    f_max = vp[IDX_F_MAX]
    f0, f1, f2, f3, s0, s1, s2 = mix_quad_x(
        c[C_COLLECTIVE],
        tau_x,
        tau_y,
        tau_z,
        fp[COL_IDLE_THRUST] * f_max,
        f_max,
        vp[IDX_ARM_MOMENT],
        vp[IDX_KAPPA],
    )
    c[C_SAT] = s0
    c[C_SAT + 1] = s1
    c[C_SAT + 2] = s2
    kf = vp[IDX_KF]
    c[C_OMEGA_CMD] = rotor_speed_for_thrust(f0, kf)
    c[C_OMEGA_CMD + 1] = rotor_speed_for_thrust(f1, kf)
    c[C_OMEGA_CMD + 2] = rotor_speed_for_thrust(f2, kf)
    c[C_OMEGA_CMD + 3] = rotor_speed_for_thrust(f3, kf)


@njit(**JIT)
def _write_outputs(x, o, vp):
    kf = vp[IDX_KF]
    total = 0.0
    for j in range(4):
        f = rotor_thrust(x[ROTOR + j], kf)
        o[O_MOTOR + j] = f
        total += f
    o[O_THRUST] = total
    r = rotation_matrix(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3])
    o[O_YAW] = yaw_of(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3])
    o[O_YAW_RATE] = r[6] * x[RATE] + r[7] * x[RATE + 1] + r[8] * x[RATE + 2]
    o[O_TILT] = math.acos(min(max(r[8], -1.0), 1.0))


@njit(**JIT_INLINE)
def _control(x, c, sp, fp, vp, armed, landed, tick, h, att_div, pos_div):
    """The cascade for one physics step: reset while disarmed; else the position loop every
    ``pos_div`` steps, the attitude loop every ``att_div``, the rate loop every step."""
    if not armed:
        if tick % pos_div == 0:
            _reset_controller(x, c)
        for j in range(4):
            c[C_OMEGA_CMD + j] = 0.0
    else:
        if tick % pos_div == 0:
            _outer_loop(x, c, sp, fp, vp, landed, h * pos_div)
        if tick % att_div == 0:
            _attitude_loop(x, c, fp)
        _inner_loop(x, c, fp, vp, landed, h)


@njit(**JIT)
def fleet_step(
    state,
    ctrl,
    setpoints,
    flight,
    vp,
    wind,
    out,
    armed,
    landed,
    clock,
    n_sub,
    h,
    att_div,
    pos_div,
    work,
):
    """Advance every vehicle by ``n_sub`` physics steps of ``h`` s; ``clock[0]`` counts steps."""
    tick0 = clock[0]
    k_stage, x_stage, k_sum = work[0], work[1], work[2]
    for i in range(state.shape[0]):
        x = state[i]
        c = ctrl[i]
        fp = flight[i]
        wx, wy, wz = wind[i, 0], wind[i, 1], wind[i, 2]
        vx = vy = vz = 0.0
        for s in range(n_sub):
            _control(
                x, c, setpoints[i], fp, vp, armed[i], landed[i], tick0 + s, h, att_div, pos_div
            )
            px, py = x[POS], x[POS + 1]
            vx, vy, vz = x[VEL], x[VEL + 1], x[VEL + 2]
            rk4_step(
                x,
                c[C_OMEGA_CMD],
                c[C_OMEGA_CMD + 1],
                c[C_OMEGA_CMD + 2],
                c[C_OMEGA_CMD + 3],
                wx,
                wy,
                wz,
                vp,
                h,
                k_stage,
                x_stage,
                k_sum,
            )
            resting = x[POS + 2] <= 0.0 and ground_contact(x, vp, h, px, py, vx, vy)
            speed2 = x[VEL] ** 2 + x[VEL + 1] ** 2 + x[VEL + 2] ** 2
            landed[i] = resting and speed2 < _LANDED_SPEED**2
        o = out[i]
        if n_sub > 0:
            o[O_ACC] = (x[VEL] - vx) / h
            o[O_ACC + 1] = (x[VEL + 1] - vy) / h
            o[O_ACC + 2] = (x[VEL + 2] - vz) / h
        _write_outputs(x, o, vp)
    clock[0] = tick0 + n_sub


def _flush_stale_kernel_caches() -> None:
    """Drop numba cache entries older than any kernel source file.

    numba validates a cached function against its own file only, but these kernels inline code
    and column constants from the other modules: after editing, say, ``dynamics.py`` the cached
    ``fleet_step`` would silently keep the old physics. Best effort; never fatal.
    """
    modules = (
        vehicle_params, dynamics, flight_params, position, attitude, rate, mixer,
        rotation, jit, sys.modules[__name__],
    )  # fmt: skip
    try:
        newest = max(os.path.getmtime(module.__file__) for module in modules)
        for module in modules:
            for obj in vars(module).values():
                if not isinstance(obj, Dispatcher) or obj.__module__ != module.__name__:
                    continue
                index = obj._cache._cache_file._index_path
                if os.path.exists(index) and os.path.getmtime(index) < newest:
                    obj._cache.flush()
    except (OSError, AttributeError, TypeError):
        pass


_flush_stale_kernel_caches()
