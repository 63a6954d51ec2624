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

import numpy as np

from sitl_bridge.flight_control.params import FlightControlParams, px4_to_column
from sitl_bridge.flight_control.position import SETPOINT_SIZE, SP_YAW, SP_YAW_RATE
from sitl_bridge.vehicle.dynamics import POS, QUAT, RATE, ROTOR, STATE_SIZE, VEL
from sitl_bridge.vehicle.kernel import (
    C_COLLECTIVE,
    C_OMEGA_CMD,
    C_Q_SP,
    CTRL_SIZE,
    O_ACC,
    O_MOTOR,
    O_THRUST,
    O_TILT,
    O_YAW,
    O_YAW_RATE,
    OUT_SIZE,
    fleet_step,
)
from sitl_bridge.vehicle.params import QuadrotorParams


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
