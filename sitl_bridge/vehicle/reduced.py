"""The paper's reduced tracking model (eqs. 10-15) as a fleet plant.

xi'' = F(xi, xi') + g(psi) U + Delta, with U the body-frame input. Given an inertial acceleration
setpoint a, the body input is U = g(psi)^-1 (a - F), so the inertial motion is exactly a + Delta:
an ideal attitude loop. Delta is the rotor drag of the air-relative velocity at hover rotor
speed, the same aerodynamic law the 6-DOF plant uses. The yaw channel follows its rate setpoint
ideally. Only acceleration and yaw-rate setpoints are flown (what the companion sends).
"""

from __future__ import annotations

import numpy as np

from companion.frames import wrap
from sitl_bridge.vehicle.params import QuadrotorParams

GRAVITY = 9.81


class ReducedSetpoints:
    """The two setpoints the reduced model flies; unset (NaN) means zero."""

    def __init__(self, n: int) -> None:
        self.acceleration = np.full((n, 3), np.nan)
        """(N, 3) world ENU acceleration setpoint, m/s^2."""
        self.yaw_rate = np.full(n, np.nan)
        """(N,) yaw-rate setpoint, rad/s."""


class ReducedPlant:
    """Batched double integrator with the paper's F, g and a drag disturbance."""

    def __init__(self, n: int, params: QuadrotorParams | None = None) -> None:
        self.params = params or QuadrotorParams()
        self.n = n
        self.setpoint = ReducedSetpoints(n)
        self.armed = np.zeros(n, dtype=bool)
        self.position = np.zeros((n, 3))
        self.velocity = np.zeros((n, 3))
        self.yaw = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.acceleration = np.zeros((n, 3))
        self.body_input = np.zeros((n, 4))
        """(N, 4) the paper's U = [a_x, a_y, a_z, yaw''] in the body frame, last step."""
        self.tilt = np.zeros(n)
        """(N,) always 0: the reduced model has no attitude (the Plant contract's tilt)."""
        # Linear drag per unit mass at hover rotor speed: a = -c (v - wind).
        hover_speed = np.sqrt(self.params.mass * GRAVITY / (4.0 * self.params.thrust_coefficient))
        rotor_sum = 4.0 * hover_speed
        self._drag = (
            rotor_sum
            / self.params.mass
            * np.array([self.params.drag_xy, self.params.drag_xy, self.params.drag_z])
        )

    def reset(self, positions: np.ndarray, yaws: np.ndarray) -> None:
        self.position[...] = positions
        self.velocity[...] = 0.0
        self.yaw[...] = yaws
        self.yaw_rate[...] = 0.0
        self.acceleration[...] = 0.0
        self.armed[...] = False

    @property
    def landed(self) -> np.ndarray:
        return (self.position[:, 2] <= 1e-6) & (np.abs(self.velocity[:, 2]) < 1e-3)

    def step(self, dt: float, wind: np.ndarray) -> None:
        acc = np.nan_to_num(self.setpoint.acceleration, nan=0.0)
        yaw_rate = np.nan_to_num(self.setpoint.yaw_rate, nan=0.0)
        acc = np.where(self.armed[:, None], acc, np.array([0.0, 0.0, -GRAVITY]))
        yaw_rate = np.where(self.armed, yaw_rate, 0.0)
        self._record_body_input(acc, yaw_rate, dt)
        disturbance = -self._drag * (self.velocity - wind)
        total = acc + disturbance
        # Semi-implicit Euler is exact enough at the 100 Hz control step for a double integrator.
        self.velocity += dt * total
        self.position += dt * self.velocity
        ground = self.position[:, 2] < 0.0
        if ground.any():
            self.position[ground, 2] = 0.0
            self.velocity[ground] = 0.0
        self.acceleration[...] = total
        self.yaw_rate[...] = yaw_rate
        self.yaw[...] = wrap(self.yaw + dt * yaw_rate)

    def _record_body_input(self, acc: np.ndarray, yaw_rate: np.ndarray, dt: float) -> None:
        """U = g(psi)^-1 (a - F): what the paper's reduced-model controller outputs."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        r = self.yaw_rate
        vx, vy = self.velocity[:, 0], self.velocity[:, 1]
        fx = -r * (vx * s + vy * c)
        fy = r * (vx * c - vy * s)
        ax, ay = acc[:, 0] - fx, acc[:, 1] - fy
        self.body_input[:, 0] = c * ax + s * ay
        self.body_input[:, 1] = -s * ax + c * ay
        self.body_input[:, 2] = acc[:, 2]
        self.body_input[:, 3] = (yaw_rate - r) / dt
