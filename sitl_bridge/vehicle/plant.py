"""The batched 6-DOF plant: N quadrotors, each with a PX4-like flight controller, one numba call.

Loop rates inside :func:`fleet_step` (physics_hz = 1000 by default):

* every physics step (1 kHz): rate PID → mixer → rotor commands, RK4 of the rigid body and
  motors with those commands held, ground contact;
* every ``physics_hz / 250`` steps (250 Hz): attitude loop → body-rate setpoint;
* every ``physics_hz / 100`` steps (100 Hz): setpoint resolution, position/velocity control,
  acceleration → thrust vector → attitude setpoint and collective thrust.

A call ``step(0.01, wind)`` therefore runs one outer update followed by ten physics steps, so a
setpoint written before the call acts from its first substep.

Setpoint semantics (world ENU, NaN = unset, per axis as PX4's ignore bits):

* position → tracked, velocity (if set) is feed-forward; velocity only → tracked; acceleration
  is feed-forward, or passed straight through on axes with neither position nor velocity.
* An armed vehicle whose setpoint leaves some axis with nothing set (including all NaN) holds
  the position it had when that happened. PX4 would reject such a setpoint and fail over; a
  simulator is safer holding.
* yaw finite → tracked (yaw_rate, if finite, is feed-forward). yaw NaN and yaw_rate finite →
  the rate is followed by integrating an internal yaw setpoint from the current heading (kept
  within 0.5 rad of the actual heading so saturation cannot wind it up), plus feed-forward.
  Both NaN → the heading at that moment is held.

Landed: on the ground, rotor lift below weight and speed below 0.1 m/s. While landed the
controller integrators are cleared and, unless the cascade asks for more than 0.5 m/s² up (a
take-off), the motors stay at idle as PX4's land detector keeps them.

Cost (2-core Xeon, see ``tests/bench/bench_physics.py``): ≈ 17 µs per ``step(0.01)`` for 8
vehicles, ≈ 2 µs per vehicle beyond that, linear. The hot path passes scalars, not arrays, between
numba functions (each array argument costs a reference-count round trip) and inlines the small
leaf functions; that took the call from 50 µs to 17 µs. The first call compiles for ≈ 7 s, later
processes load numba's on-disk cache in ≈ 0.3 s (:func:`warm_up` does it up front).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
from numba import njit
from numba.core.dispatcher import Dispatcher

from sitl_bridge.flight_control import attitude, mixer, position, rate
from sitl_bridge.flight_control import params as flight_params
from sitl_bridge.flight_control.attitude import attitude_control, thrust_to_attitude
from sitl_bridge.flight_control.mixer import mix_quad_x, rotor_speed_for_thrust
from sitl_bridge.flight_control.params import (
    COL_IDLE_THRUST,
    COL_THR_HOVER,
    COL_VEL_DERIV_CUTOFF,
    FlightControlParams,
    px4_to_column,
)
from sitl_bridge.flight_control.position import (
    SETPOINT_SIZE,
    SP_YAW,
    SP_YAW_RATE,
    position_velocity_control,
    setpoint_is_complete,
)
from sitl_bridge.flight_control.rate import rate_control
from sitl_bridge.vehicle import dynamics
from sitl_bridge.vehicle import params as vehicle_params
from sitl_bridge.vehicle.dynamics import (
    POS,
    QUAT,
    RATE,
    ROTOR,
    STATE_SIZE,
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
    QuadrotorParams,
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
CTRL_SIZE = C_RESOLVED_SP + SETPOINT_SIZE

# Output columns (per vehicle), refreshed at the end of every call.
O_ACC = 0  # 3: world acceleration over the last physics step
O_THRUST = 3
O_MOTOR = 4  # 4
O_YAW = 8
O_YAW_RATE = 9
O_TILT = 10
OUT_SIZE = 11

_YAW_LEAD_MAX = 0.5
_TAKEOFF_ACCEL = 0.5
_LANDED_SPEED = 0.1
_JIT = {"cache": True, "error_model": "numpy"}


@njit(**_JIT)
def _wrap(angle):
    return math.atan2(math.sin(angle), math.cos(angle))


@njit(**_JIT)
def _reset_controller(x, c):
    """Forget integrators, filters and captured holds; aim at the current attitude, zero thrust."""
    for j in range(CTRL_SIZE):
        c[j] = 0.0
    for j in range(4):
        c[C_Q_SP + j] = x[QUAT + j]


@njit(**_JIT)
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


@njit(**_JIT)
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
    if landed:
        for j in range(3):
            vel_int[j] = 0.0
    tx, ty, tz = position_velocity_control(
        resolved,
        x[POS : POS + 3],
        x[VEL : VEL + 3],
        c[C_ACC_FILT : C_ACC_FILT + 3],
        fp,
        vel_int,
        g,
        dt,
    )
    wants_takeoff = tz * g / fp[COL_THR_HOVER] - g > _TAKEOFF_ACCEL
    if landed and not wants_takeoff:
        tx, ty, tz = 0.0, 0.0, 0.0  # idle on the ground
    qw, qx, qy, qz = thrust_to_attitude(tx, ty, tz, yaw_sp)
    c[C_Q_SP] = qw
    c[C_Q_SP + 1] = qx
    c[C_Q_SP + 2] = qy
    c[C_Q_SP + 3] = qz
    c[C_COLLECTIVE] = math.sqrt(tx * tx + ty * ty + tz * tz) * 4.0 * vp[IDX_F_MAX]
    c[C_YAW_FF] = yaw_ff


@njit(**_JIT)
def _attitude_loop(x, c, fp):
    """250 Hz: attitude setpoint → body-rate setpoint."""
    p_sp, q_sp, r_sp = attitude_control(x[QUAT : QUAT + 4], c[C_Q_SP : C_Q_SP + 4], c[C_YAW_FF], fp)
    c[C_RATE_SP] = p_sp
    c[C_RATE_SP + 1] = q_sp
    c[C_RATE_SP + 2] = r_sp


@njit(**_JIT)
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


@njit(**_JIT)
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


@njit(**_JIT)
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
            tick = tick0 + s
            if not armed[i]:
                if tick % pos_div == 0:
                    _reset_controller(x, c)
                for j in range(4):
                    c[C_OMEGA_CMD + j] = 0.0
            else:
                if tick % pos_div == 0:
                    _outer_loop(x, c, setpoints[i], fp, vp, landed[i], h * pos_div)
                if tick % att_div == 0:
                    _attitude_loop(x, c, fp)
                _inner_loop(x, c, fp, vp, landed[i], h)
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
        sys.modules[__name__],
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


def _read_only(view: np.ndarray) -> np.ndarray:
    view = view.view()
    view.flags.writeable = False
    return view


class Setpoints:
    """Offboard setpoints of the whole fleet (world ENU, SI; NaN = unset).

    Each attribute is a writable view into the one (N, 11) array the kernel reads: write
    elements (``sp.velocity[i] = v``) or assign whole arrays (``sp.yaw = yaws``, copied in).
    """

    __slots__ = ("_acceleration", "_buffer", "_position", "_velocity", "_yaw", "_yaw_rate")

    def __init__(self, buffer: np.ndarray) -> None:
        self._buffer = buffer
        self._position = buffer[:, 0:3]
        self._velocity = buffer[:, 3:6]
        self._acceleration = buffer[:, 6:9]
        self._yaw = buffer[:, SP_YAW]
        self._yaw_rate = buffer[:, SP_YAW_RATE]

    @property
    def position(self) -> np.ndarray:
        """(N, 3) position setpoint, m."""
        return self._position

    @position.setter
    def position(self, value: np.ndarray) -> None:
        self._position[...] = value

    @property
    def velocity(self) -> np.ndarray:
        """(N, 3) velocity setpoint (feed-forward when a position is set), m/s."""
        return self._velocity

    @velocity.setter
    def velocity(self, value: np.ndarray) -> None:
        self._velocity[...] = value

    @property
    def acceleration(self) -> np.ndarray:
        """(N, 3) acceleration setpoint or feed-forward, m/s²."""
        return self._acceleration

    @acceleration.setter
    def acceleration(self, value: np.ndarray) -> None:
        self._acceleration[...] = value

    @property
    def yaw(self) -> np.ndarray:
        """(N,) heading setpoint, rad, counter-clockwise from east."""
        return self._yaw

    @yaw.setter
    def yaw(self, value: np.ndarray) -> None:
        self._yaw[...] = value

    @property
    def yaw_rate(self) -> np.ndarray:
        """(N,) yaw-rate setpoint about world up, rad/s."""
        return self._yaw_rate

    @yaw_rate.setter
    def yaw_rate(self, value: np.ndarray) -> None:
        self._yaw_rate[...] = value

    def clear(self, i: int | None = None) -> None:
        """Unset everything (of vehicle ``i`` only, if given): the vehicle then holds position."""
        if i is None:
            self._buffer[...] = np.nan
        else:
            self._buffer[i] = np.nan


class SixDofPlant:
    """N quadrotors with PX4-like flight controllers, advanced together by one numba call.

    The state arrays are owned here; the public attributes are live read-only views (copy them
    to keep a snapshot). See the module docstring for loop rates and setpoint semantics.
    """

    def __init__(
        self,
        n: int,
        params: QuadrotorParams | None = None,
        flight: FlightControlParams | None = None,
        physics_hz: float = 1000.0,
    ) -> None:
        if n < 1:
            raise ValueError("a fleet needs at least one vehicle")
        self.n = n
        self.params = params if params is not None else QuadrotorParams()
        self.flight = (flight if flight is not None else FlightControlParams()).resolved(
            self.params
        )
        self.physics_hz = float(physics_hz)
        self._h = 1.0 / self.physics_hz
        self._att_div = max(1, round(self.physics_hz / 250.0))
        self._pos_div = max(1, round(self.physics_hz / 100.0))
        self._vp = self.params.as_array()
        self._flight = np.tile(self.flight.as_array(self.params), (n, 1))
        self._state = np.zeros((n, STATE_SIZE))
        self._ctrl = np.zeros((n, CTRL_SIZE))
        self._out = np.zeros((n, OUT_SIZE))
        self._armed = np.zeros(n, dtype=np.bool_)
        self._landed = np.zeros(n, dtype=np.bool_)
        self._clock = np.zeros(1, dtype=np.int64)
        self._work = np.zeros((3, STATE_SIZE))
        self.setpoint = Setpoints(np.full((n, SETPOINT_SIZE), np.nan))

        s, o = self._state, self._out
        self.position = _read_only(s[:, POS : POS + 3])
        self.velocity = _read_only(s[:, VEL : VEL + 3])
        self.quaternion = _read_only(s[:, QUAT : QUAT + 4])
        self.body_rates = _read_only(s[:, RATE : RATE + 3])
        self.rotor_speeds = _read_only(s[:, ROTOR : ROTOR + 4])
        self.acceleration = _read_only(o[:, O_ACC : O_ACC + 3])
        self.thrust = _read_only(o[:, O_THRUST])
        self.motor_thrusts = _read_only(o[:, O_MOTOR : O_MOTOR + 4])
        self.yaw = _read_only(o[:, O_YAW])
        self.yaw_rate = _read_only(o[:, O_YAW_RATE])
        self.tilt = _read_only(o[:, O_TILT])
        self.landed = _read_only(self._landed)
        self.reset(np.zeros((n, 3)), np.zeros(n))

    @property
    def armed(self) -> np.ndarray:
        """(N,) bool, writable: disarmed motors stop and the controller forgets its state."""
        return self._armed

    @armed.setter
    def armed(self, value: np.ndarray) -> None:
        self._armed[...] = value

    @property
    def time(self) -> float:
        """Simulated seconds since the last :meth:`reset`."""
        return float(self._clock[0]) * self._h

    @property
    def flight_params(self) -> np.ndarray:
        """(N, P) read-only view of the per-vehicle controller parameters (SI, ``COL_*``)."""
        return _read_only(self._flight)

    def reset(self, positions: np.ndarray, yaws: np.ndarray) -> None:
        """Place every vehicle level and at rest; z ≤ 0 → landed and disarmed, z > 0 → hovering.

        A vehicle spawned in the air is armed with its rotors at hover speed and, with no
        setpoint, holds where it is. All setpoints are cleared.
        """
        positions = np.asarray(positions, dtype=np.float64).reshape(self.n, 3)
        yaws = np.asarray(yaws, dtype=np.float64).reshape(self.n)
        airborne = positions[:, 2] > 0.0
        s = self._state
        s[...] = 0.0
        s[:, POS : POS + 3] = positions
        s[:, POS + 2] = np.maximum(positions[:, 2], 0.0)
        s[:, QUAT] = np.cos(0.5 * yaws)
        s[:, QUAT + 3] = np.sin(0.5 * yaws)
        s[airborne, ROTOR : ROTOR + 4] = self.params.hover_rotor_speed
        self._ctrl[...] = 0.0
        self._ctrl[:, C_Q_SP : C_Q_SP + 4] = s[:, QUAT : QUAT + 4]
        self._ctrl[airborne, C_OMEGA_CMD : C_OMEGA_CMD + 4] = self.params.hover_rotor_speed
        self._ctrl[airborne, C_COLLECTIVE] = self.params.weight
        self._armed[...] = airborne
        self._landed[...] = ~airborne
        self._clock[0] = 0
        self.setpoint.clear()
        self._out[...] = 0.0
        self.step(0.0, np.zeros((self.n, 3)))

    def step(self, dt: float, wind: np.ndarray) -> None:
        """Advance ``dt`` s (a whole number of physics steps) with ``wind`` (N, 3) ENU m/s held."""
        steps = dt * self.physics_hz
        n_sub = round(steps)
        if abs(steps - n_sub) > 1e-6 * max(1.0, steps):
            raise ValueError(f"dt = {dt} s is not a whole number of {self._h} s physics steps")
        if not (
            isinstance(wind, np.ndarray)
            and wind.dtype == np.float64
            and wind.flags.c_contiguous
            and wind.shape == (self.n, 3)
        ):
            wind = np.ascontiguousarray(np.broadcast_to(wind, (self.n, 3)), dtype=np.float64)
        fleet_step(
            self._state,
            self._ctrl,
            self.setpoint._buffer,
            self._flight,
            self._vp,
            wind,
            self._out,
            self._armed,
            self._landed,
            self._clock,
            n_sub,
            self._h,
            self._att_div,
            self._pos_div,
            self._work,
        )

    def set_flight_param(self, i: int, name: str, value: float) -> None:
        """Set PX4 parameter ``name`` (PX4 units, e.g. degrees for MPC_TILTMAX_AIR) on vehicle i.

        Only vehicle ``i`` is affected. Raises KeyError for parameters the controller lacks.
        """
        column, si_value = px4_to_column(name, value)
        self._flight[i, column] = si_value

    def reset_controller(self, i: int) -> None:
        """Clear vehicle ``i``'s integrators, filters and captured holds (e.g. on a mode change)."""
        c = self._ctrl[i]
        keep = c[C_Q_SP : C_COLLECTIVE + 1].copy(), c[C_OMEGA_CMD : C_OMEGA_CMD + 4].copy()
        c[...] = 0.0
        c[C_Q_SP : C_COLLECTIVE + 1], c[C_OMEGA_CMD : C_OMEGA_CMD + 4] = keep


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the kernels now rather than on first use."""
    plant = SixDofPlant(1)
    plant.reset(np.array([[0.0, 0.0, 1.0]]), np.zeros(1))
    plant.step(0.01, np.zeros((1, 3)))
