"""Physical constants of the simulated micro-quadrotor (Katt & Castañeda, Drones 9, 724, 2025).

The kernel reads them from a flat float64 array; the ``IDX_*`` constants name its columns so a
numba function can say ``vp[IDX_MASS]`` instead of a bare number. Frames: body FLU, world ENU.

Motor layout (PX4 quad-X order, seen from above, x forward, y left):

    index  position      spin (seen from above)   spin sign s_i
    0      front-right   counter-clockwise        +1
    1      rear-left     counter-clockwise        +1
    2      front-left    clockwise                -1
    3      rear-right    clockwise                -1

A rotor spinning counter-clockwise seen from above has its angular velocity along +z body, so
its drag reaction torque on the airframe is along -z: tau_z = -kappa * sum(s_i * F_i).
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numpy as np

MOTOR_X_SIGN = (1.0, -1.0, 1.0, -1.0)
"""Sign of each motor's body-x position (front +1, rear -1), PX4 quad-X order."""
MOTOR_Y_SIGN = (-1.0, 1.0, 1.0, -1.0)
"""Sign of each motor's body-y position (left +1, right -1), PX4 quad-X order."""
MOTOR_SPIN = (1.0, 1.0, -1.0, -1.0)
"""Spin sign of each rotor: +1 counter-clockwise seen from above (angular velocity along +z)."""


@dataclass(frozen=True)
class QuadrotorParams:
    """The paper's 60 g X-quadrotor with stronger-than-stock motors (see ``max_motor_thrust``)."""

    arm_length: float = 0.058
    """Centre-to-rotor distance l, m (paper). The X layout puts the roll/pitch lever at l/√2."""
    mass: float = 0.060
    """Take-off mass m, kg (paper)."""
    inertia_xx: float = 3.073e-5
    """Body-x (roll) moment of inertia, kg m² (paper)."""
    inertia_yy: float = 3.084e-5
    """Body-y (pitch) moment of inertia, kg m² (paper)."""
    inertia_zz: float = 5.968e-5
    """Body-z (yaw) moment of inertia, kg m² (paper)."""
    rotor_inertia: float = 8.801e-8
    """Inertia J_r of one rotor (propeller + motor bell) about its spin axis, kg m² (paper)."""
    thrust_coefficient: float = 2.88e-8
    """k_f in F = k_f Ω², N/(rad/s)² (gym-pybullet-drones' Crazyflie value)."""
    torque_ratio: float = 0.006
    """κ = k_m / k_f, m: rotor drag torque per newton of thrust (Förster / Crazyflie firmware)."""
    motor_time_constant: float = 0.03
    """τ_m of the first-order rotor-speed lag, s.

    0.03 s is the fast end of the 0.03–0.07 s reported for Crazyflie-class motors: the paper's
    vehicle needs motors twice as strong as stock (see ``max_motor_thrust``), whose larger torque
    spins the same 8.8e-8 kg m² rotor up at least as fast. It is also what lets the rate loop close
    at ≥ 25 rad/s with ≈ 60° phase margin; a 0.05 s lag (pole at 20 rad/s) would hold the rate
    loop to ≈ 11 rad/s for the same margin, too close to the 6.5 rad/s attitude loop above it.
    """
    max_motor_thrust: float = 0.294
    """Thrust of one motor at full command, N.

    0.294 N gives thrust/weight = 4·0.294 / (0.060·9.81) ≈ 2.0 and hover at ≈ 50 % thrust, 71 % of
    full rotor speed. Stock Crazyflie motors (0.159 N) give T/W ≈ 1.08: hover at 92 % of full speed
    leaves no authority to tilt, climb or reject gusts, so they cannot fly the paper's manoeuvres.
    At T/W = 2 the 45° tilt limit, not the motors, caps horizontal acceleration (9.8 m/s²).
    """
    drag_xy: float = 9.1785e-7
    """k_d, kg/rad: body-x/y rotor drag per (rad/s summed rotor speed)·(m/s airspeed) (Förster)."""
    drag_z: float = 10.311e-7
    """k_z, kg/rad: body-z rotor drag coefficient, same form as ``drag_xy`` (Förster)."""
    gravity: float = 9.81
    """Gravitational acceleration g, m/s², acting along -z world (ENU)."""
    ground_friction: float = 0.5
    """Coulomb friction coefficient between landing gear and ground; stops a landed slide."""

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{field.name} must be finite and non-negative, got {value}")
        if self.mass <= 0.0 or self.motor_time_constant <= 0.0 or self.thrust_coefficient <= 0.0:
            raise ValueError("mass, motor_time_constant and thrust_coefficient must be positive")

    @property
    def weight(self) -> float:
        """m g, N."""
        return self.mass * self.gravity

    @property
    def max_total_thrust(self) -> float:
        """Collective thrust with all four motors at full command, N."""
        return 4.0 * self.max_motor_thrust

    @property
    def thrust_to_weight(self) -> float:
        """Maximum collective thrust over weight (≈ 2 for the default motors)."""
        return self.max_total_thrust / self.weight

    @property
    def hover_thrust_fraction(self) -> float:
        """Collective thrust needed to hover as a fraction of maximum: the true MPC_THR_HOVER."""
        return self.weight / self.max_total_thrust

    @property
    def arm_moment(self) -> float:
        """Roll/pitch lever of each rotor in the X layout, l/√2, m."""
        return self.arm_length / math.sqrt(2.0)

    @property
    def hover_rotor_speed(self) -> float:
        """Rotor speed at which four rotors carry the weight, rad/s."""
        return math.sqrt(self.weight / (4.0 * self.thrust_coefficient))

    @property
    def max_rotor_speed(self) -> float:
        """Rotor speed at full thrust, rad/s."""
        return math.sqrt(self.max_motor_thrust / self.thrust_coefficient)

    def as_array(self) -> np.ndarray:
        """Flat float64 copy in ``IDX_*`` column order (the numba kernel's view of the vehicle)."""
        return np.array((*astuple(self), self.arm_moment), dtype=np.float64)


_NAMES = [f.name for f in fields(QuadrotorParams)]
IDX_ARM_LENGTH = _NAMES.index("arm_length")
IDX_MASS = _NAMES.index("mass")
IDX_JXX = _NAMES.index("inertia_xx")
IDX_JYY = _NAMES.index("inertia_yy")
IDX_JZZ = _NAMES.index("inertia_zz")
IDX_JR = _NAMES.index("rotor_inertia")
IDX_KF = _NAMES.index("thrust_coefficient")
IDX_KAPPA = _NAMES.index("torque_ratio")
IDX_TAU_M = _NAMES.index("motor_time_constant")
IDX_F_MAX = _NAMES.index("max_motor_thrust")
IDX_KD = _NAMES.index("drag_xy")
IDX_KZ = _NAMES.index("drag_z")
IDX_G = _NAMES.index("gravity")
IDX_MU = _NAMES.index("ground_friction")
IDX_ARM_MOMENT = len(_NAMES)
VEHICLE_ARRAY_SIZE = len(_NAMES) + 1
del _NAMES
