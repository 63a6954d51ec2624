"""Gains and limits of the emulated PX4 multicopter cascade, one row per vehicle.

Every field mirrors a PX4 parameter. The dataclass stores SI units (radians, rad/s) because the
kernel wants them; PX4 names and PX4 units (degrees for MPC_TILTMAX_AIR and the MC_*RATE_MAX
limits) are used only by :func:`px4_to_column`, which the emulated autopilot's PARAM_SET goes
through. The rate-loop gains are the exception: PX4's MC_*RATE_P/I/D act on a normalised torque
whose scale depends on the airframe, so here they are angular-acceleration gains
((rad/s²) per (rad/s)), multiplied by the inertia in the kernel; their values are not PX4's.

Bandwidths are kept separated, outer to inner: position 0.95 < velocity 1.8 < attitude 6.5 <
roll/pitch rate: open-loop crossover 26 rad/s with 61° phase margin (linear model with the 0.03 s
motor lag and 1.5 ms of sampling delay), closed-loop −3 dB at ≈ 35 rad/s and 90 % step rise in
72 ms measured on the nonlinear plant. Yaw rate is slower (90 % in ≈ 0.17 s): its aerodynamic
torque is weak, although the rotors' spin-up reaction gives it a fast first 60 %.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields, replace
from types import MappingProxyType
from typing import Protocol

import numpy as np


class Airframe(Protocol):
    """What the cascade needs of the airframe it flies (``QuadrotorParams`` provides it)."""

    @property
    def hover_thrust_fraction(self) -> float: ...


@dataclass(frozen=True)
class FlightControlParams:
    """The emulated autopilot's position, attitude and rate controller settings."""

    xy_p: float = 0.95
    """MPC_XY_P: horizontal position error → velocity setpoint gain, 1/s."""
    z_p: float = 1.0
    """MPC_Z_P: vertical position error → velocity setpoint gain, 1/s."""
    xy_vel_p: float = 1.8
    """MPC_XY_VEL_P_ACC: horizontal velocity error → acceleration, 1/s."""
    xy_vel_i: float = 0.4
    """MPC_XY_VEL_I_ACC: horizontal velocity integral gain, 1/s²."""
    xy_vel_d: float = 0.2
    """MPC_XY_VEL_D_ACC: horizontal damping on the measured acceleration, dimensionless."""
    z_vel_p: float = 4.0
    """MPC_Z_VEL_P_ACC: vertical velocity error → acceleration, 1/s."""
    z_vel_i: float = 2.0
    """MPC_Z_VEL_I_ACC: vertical velocity integral gain, 1/s²."""
    z_vel_d: float = 0.0
    """MPC_Z_VEL_D_ACC: vertical damping on the measured acceleration, dimensionless."""
    vel_deriv_cutoff: float = 5.0
    """MPC_VELD_LP: low-pass cut-off of the measured acceleration used by the D terms, Hz."""
    xy_vel_max: float = 12.0
    """MPC_XY_VEL_MAX: horizontal velocity setpoint limit, m/s (PX4 default)."""
    z_vel_max_up: float = 3.0
    """MPC_Z_VEL_MAX_UP: climb-rate limit, m/s."""
    z_vel_max_down: float = 1.5
    """MPC_Z_VEL_MAX_DN: descent-rate limit, m/s."""
    tilt_max: float = math.radians(45.0)
    """MPC_TILTMAX_AIR: tilt limit of the thrust setpoint, rad (PX4 unit: degrees)."""
    thr_hover: float = math.nan
    """MPC_THR_HOVER: collective thrust fraction assumed to hover; NaN = the vehicle's true one."""
    thr_min: float = 0.12
    """MPC_THR_MIN: minimum collective thrust fraction in flight."""
    thr_max: float = 1.0
    """MPC_THR_MAX: maximum collective thrust fraction."""
    idle_thrust: float = 0.055
    """DSHOT_MIN: per-motor thrust fraction of an armed motor at idle (floor of the mixer)."""
    roll_p: float = 6.5
    """MC_ROLL_P: roll angle error → roll-rate setpoint, 1/s."""
    pitch_p: float = 6.5
    """MC_PITCH_P: pitch angle error → pitch-rate setpoint, 1/s."""
    yaw_p: float = 2.8
    """MC_YAW_P: yaw angle error → yaw-rate setpoint, 1/s."""
    yaw_weight: float = 0.4
    """MC_YAW_WEIGHT: how much yaw error may rotate the thrust axis (0 = tilt first, 1 = equal)."""
    roll_rate_max: float = math.radians(220.0)
    """MC_ROLLRATE_MAX: roll-rate setpoint limit, rad/s (PX4 unit: deg/s)."""
    pitch_rate_max: float = math.radians(220.0)
    """MC_PITCHRATE_MAX: pitch-rate setpoint limit, rad/s (PX4 unit: deg/s)."""
    yaw_rate_max: float = math.radians(200.0)
    """MC_YAWRATE_MAX: yaw-rate setpoint limit, rad/s (PX4 unit: deg/s)."""
    roll_rate_p: float = 32.0
    """MC_ROLLRATE_P, SI: roll-rate error → angular acceleration, 1/s (×Ixx → torque).

    Sets the rate-loop crossover (≈ 26 rad/s): ≥ 25 rad/s to sit well above the attitude loop,
    yet below the 33 rad/s motor pole so that the phase margin stays ≈ 60°.
    """
    roll_rate_i: float = 40.0
    """MC_ROLLRATE_I, SI: roll-rate integral gain, 1/s² (about PX4's I/P ratio, 0.2/0.15 s⁻¹)."""
    roll_rate_d: float = 0.3
    """MC_ROLLRATE_D, SI: damping on the measured roll acceleration, dimensionless (D/P 0.01 s)."""
    pitch_rate_p: float = 32.0
    """MC_PITCHRATE_P, SI: pitch-rate error → angular acceleration, 1/s (×Iyy → torque)."""
    pitch_rate_i: float = 40.0
    """MC_PITCHRATE_I, SI: pitch-rate integral gain, 1/s²."""
    pitch_rate_d: float = 0.3
    """MC_PITCHRATE_D, SI: damping on the measured pitch acceleration, dimensionless."""
    yaw_rate_p: float = 15.0
    """MC_YAWRATE_P, SI: yaw-rate error → angular acceleration, 1/s (×Izz → torque)."""
    yaw_rate_i: float = 10.0
    """MC_YAWRATE_I, SI: yaw-rate integral gain, 1/s²."""
    yaw_rate_d: float = 0.0
    """MC_YAWRATE_D, SI: damping on the measured yaw acceleration, dimensionless."""
    roll_rate_int_lim: float = 200.0
    """MC_RR_INT_LIM, SI: roll-rate integrator limit, rad/s²."""
    pitch_rate_int_lim: float = 200.0
    """MC_PR_INT_LIM, SI: pitch-rate integrator limit, rad/s²."""
    yaw_rate_int_lim: float = 20.0
    """MC_YR_INT_LIM, SI: yaw-rate integrator limit, rad/s²."""
    takeoff_ramp_s: float = 3.0
    """MPC_TKO_RAMP_T: length of PX4's take-off ramp (below flight state), s."""
    tilt_max_land: float = math.radians(12.0)
    """MPC_TILTMAX_LND: tilt limit during the take-off ramp, rad (PX4 unit: degrees)."""
    hover_estimate: float = math.nan
    """The hover-thrust estimate PX4 flies on once in flight state (mc_hover_thrust_estimator);
    NaN = the vehicle's true hover thrust, which the estimator converges to. No PX4 parameter."""

    def resolved(self, vehicle: Airframe) -> FlightControlParams:
        """A copy with MPC_THR_HOVER and the hover estimate filled in from ``vehicle`` when NaN."""
        out = self
        if math.isnan(out.thr_hover):
            out = replace(out, thr_hover=vehicle.hover_thrust_fraction)
        if math.isnan(out.hover_estimate):
            out = replace(out, hover_estimate=vehicle.hover_thrust_fraction)
        return out

    def as_array(self, vehicle: Airframe) -> np.ndarray:
        """Flat float64 row in ``COL_*`` order, MPC_THR_HOVER resolved against ``vehicle``."""
        return np.array(astuple(self.resolved(vehicle)), dtype=np.float64)


_COLUMNS = {f.name: i for i, f in enumerate(fields(FlightControlParams))}
FLIGHT_ARRAY_SIZE = len(_COLUMNS)
COL_XY_P = _COLUMNS["xy_p"]
COL_Z_P = _COLUMNS["z_p"]
COL_XY_VEL_P = _COLUMNS["xy_vel_p"]
COL_XY_VEL_I = _COLUMNS["xy_vel_i"]
COL_XY_VEL_D = _COLUMNS["xy_vel_d"]
COL_Z_VEL_P = _COLUMNS["z_vel_p"]
COL_Z_VEL_I = _COLUMNS["z_vel_i"]
COL_Z_VEL_D = _COLUMNS["z_vel_d"]
COL_VEL_DERIV_CUTOFF = _COLUMNS["vel_deriv_cutoff"]
COL_XY_VEL_MAX = _COLUMNS["xy_vel_max"]
COL_Z_VEL_MAX_UP = _COLUMNS["z_vel_max_up"]
COL_Z_VEL_MAX_DOWN = _COLUMNS["z_vel_max_down"]
COL_TILT_MAX = _COLUMNS["tilt_max"]
COL_THR_HOVER = _COLUMNS["thr_hover"]
COL_HOVER_ESTIMATE = _COLUMNS["hover_estimate"]
COL_TAKEOFF_RAMP = _COLUMNS["takeoff_ramp_s"]
COL_TILT_MAX_LAND = _COLUMNS["tilt_max_land"]
COL_THR_MIN = _COLUMNS["thr_min"]
COL_THR_MAX = _COLUMNS["thr_max"]
COL_IDLE_THRUST = _COLUMNS["idle_thrust"]
COL_ROLL_P = _COLUMNS["roll_p"]
COL_PITCH_P = _COLUMNS["pitch_p"]
COL_YAW_P = _COLUMNS["yaw_p"]
COL_YAW_WEIGHT = _COLUMNS["yaw_weight"]
COL_ROLL_RATE_MAX = _COLUMNS["roll_rate_max"]
COL_PITCH_RATE_MAX = _COLUMNS["pitch_rate_max"]
COL_YAW_RATE_MAX = _COLUMNS["yaw_rate_max"]
COL_RATE_GAINS = _COLUMNS["roll_rate_p"]
"""Rate PID gains: P, I, D of axis k (0 roll, 1 pitch, 2 yaw) at COL_RATE_GAINS + 3k + (0, 1, 2)."""
COL_RATE_INT_LIM = _COLUMNS["roll_rate_int_lim"]
"""Rate integrator limits of (roll, pitch, yaw) at COL_RATE_INT_LIM + k."""

# The kernel indexes per-axis groups by offset; fail at import if the field order ever breaks it.
for _axis, _name in enumerate(("roll", "pitch", "yaw")):
    assert _COLUMNS[f"{_name}_p"] == COL_ROLL_P + _axis
    assert _COLUMNS[f"{_name}_rate_max"] == COL_ROLL_RATE_MAX + _axis
    assert _COLUMNS[f"{_name}_rate_p"] == COL_RATE_GAINS + 3 * _axis
    assert _COLUMNS[f"{_name}_rate_d"] == COL_RATE_GAINS + 3 * _axis + 2
    assert _COLUMNS[f"{_name}_rate_int_lim"] == COL_RATE_INT_LIM + _axis

_PX4_NAMES = {
    "MPC_XY_P": "xy_p",
    "MPC_Z_P": "z_p",
    "MPC_XY_VEL_P_ACC": "xy_vel_p",
    "MPC_XY_VEL_I_ACC": "xy_vel_i",
    "MPC_XY_VEL_D_ACC": "xy_vel_d",
    "MPC_Z_VEL_P_ACC": "z_vel_p",
    "MPC_Z_VEL_I_ACC": "z_vel_i",
    "MPC_Z_VEL_D_ACC": "z_vel_d",
    "MPC_VELD_LP": "vel_deriv_cutoff",
    "MPC_XY_VEL_MAX": "xy_vel_max",
    "MPC_Z_VEL_MAX_UP": "z_vel_max_up",
    "MPC_Z_VEL_MAX_DN": "z_vel_max_down",
    "MPC_TILTMAX_AIR": "tilt_max",
    "MPC_THR_HOVER": "thr_hover",
    "MPC_THR_MIN": "thr_min",
    "MPC_THR_MAX": "thr_max",
    "DSHOT_MIN": "idle_thrust",
    "MC_ROLL_P": "roll_p",
    "MC_PITCH_P": "pitch_p",
    "MC_YAW_P": "yaw_p",
    "MC_YAW_WEIGHT": "yaw_weight",
    "MC_ROLLRATE_MAX": "roll_rate_max",
    "MC_PITCHRATE_MAX": "pitch_rate_max",
    "MC_YAWRATE_MAX": "yaw_rate_max",
    "MC_ROLLRATE_P": "roll_rate_p",
    "MC_ROLLRATE_I": "roll_rate_i",
    "MC_ROLLRATE_D": "roll_rate_d",
    "MC_PITCHRATE_P": "pitch_rate_p",
    "MC_PITCHRATE_I": "pitch_rate_i",
    "MC_PITCHRATE_D": "pitch_rate_d",
    "MC_YAWRATE_P": "yaw_rate_p",
    "MC_YAWRATE_I": "yaw_rate_i",
    "MC_YAWRATE_D": "yaw_rate_d",
    "MC_RR_INT_LIM": "roll_rate_int_lim",
    "MC_PR_INT_LIM": "pitch_rate_int_lim",
    "MC_YR_INT_LIM": "yaw_rate_int_lim",
    "MPC_TKO_RAMP_T": "takeoff_ramp_s",
    "MPC_TILTMAX_LND": "tilt_max_land",
}
_DEGREE_PARAMS = frozenset(
    {"MPC_TILTMAX_AIR", "MPC_TILTMAX_LND", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"}
)

PX4_PARAM_NAMES = MappingProxyType(_PX4_NAMES)
"""PX4 parameter name → dataclass field name (read-only)."""


def px4_to_column(name: str, value: float) -> tuple[int, float]:
    """(column, SI value) for PX4 parameter ``name`` given in PX4's units.

    PX4 gives MPC_TILTMAX_AIR and MC_ROLLRATE_MAX / MC_PITCHRATE_MAX / MC_YAWRATE_MAX in degrees
    (per second); everything else is already SI or a fraction. Raises KeyError for names this
    controller does not model, so a PARAM_SET of an unknown name can be refused.
    """
    field = _PX4_NAMES[name.upper()]
    si_value = math.radians(value) if name.upper() in _DEGREE_PARAMS else float(value)
    return _COLUMNS[field], si_value


def column_to_px4(name: str, si_value: float) -> float:
    """Inverse of :func:`px4_to_column`'s unit conversion, for PARAM_VALUE replies."""
    return math.degrees(si_value) if name.upper() in _DEGREE_PARAMS else float(si_value)
