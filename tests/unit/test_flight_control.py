"""The emulated PX4 cascade flying the 6-DOF plant: tracking, limits, per-vehicle params, NaNs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.flight_control.params import (
    COL_TILT_MAX,
    FlightControlParams,
    column_to_px4,
    px4_to_column,
)
from sitl_bridge.flight_control.position import acceleration_to_thrust
from sitl_bridge.vehicle.plant import SixDofPlant

DT = 0.01


def _spawn(positions, yaws=None) -> SixDofPlant:
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    plant = SixDofPlant(len(positions))
    plant.reset(positions, np.zeros(len(positions)) if yaws is None else np.asarray(yaws))
    return plant


def _fly(plant: SixDofPlant, seconds: float, i: int = 0) -> dict[str, np.ndarray]:
    """Step in 10 ms control periods, recording vehicle ``i``."""
    wind = np.zeros((plant.n, 3))
    keys = ("t", "p", "v", "a", "tilt", "yaw", "yaw_rate", "landed", "thrust")
    rows: dict[str, list] = {key: [] for key in keys}
    for _ in range(round(seconds / DT)):
        plant.step(DT, wind)
        rows["t"].append(plant.time)
        rows["p"].append(plant.position[i].copy())
        rows["v"].append(plant.velocity[i].copy())
        rows["a"].append(plant.acceleration[i].copy())
        rows["tilt"].append(float(plant.tilt[i]))
        rows["yaw"].append(float(plant.yaw[i]))
        rows["yaw_rate"].append(float(plant.yaw_rate[i]))
        rows["landed"].append(bool(plant.landed[i]))
        rows["thrust"].append(float(plant.thrust[i]))
    return {key: np.array(value) for key, value in rows.items()}


def _first_time(log: dict[str, np.ndarray], condition: np.ndarray) -> float:
    assert condition.any(), "condition never met"
    return float(log["t"][np.argmax(condition)])


def test_acceleration_step_is_tracked_quickly_without_overshoot():
    plant = _spawn([0.0, 0.0, 5.0])
    plant.setpoint.acceleration[0] = [1.0, 0.0, 0.0]
    log = _fly(plant, 1.5)
    ax = log["a"][:, 0]
    # Measured: 90 % at 0.29 s (attitude loop 6.5 rad/s behind a 26 rad/s rate loop), peak 0.94
    # at 0.45 s, then rotor drag (0.14 m/s² per m/s) slowly eats into it.
    assert _first_time(log, ax >= 0.9) < 0.35
    assert ax.max() < 1.1
    assert np.abs(log["p"][:, 1]).max() < 1e-6
    assert np.abs(log["p"][:, 2] - 5.0).max() < 0.05


def test_absurd_acceleration_is_tilt_limited_with_vertical_priority():
    plant = _spawn([0.0, 0.0, 5.0])
    plant.setpoint.acceleration[0] = [50.0, 0.0, 0.0]
    log = _fly(plant, 1.0)
    tilt_max = math.radians(45.0)
    assert log["tilt"].max() <= tilt_max + math.radians(1.0)
    assert log["tilt"][-1] > tilt_max - math.radians(2.0)
    settled = log["t"] > 0.4
    assert abs(log["a"][settled, 2].mean()) < 0.3  # altitude rate held; drag is the residue
    assert log["a"][settled, 0].mean() == pytest.approx(9.81, rel=0.15)  # g tan 45°, less drag


def test_thrust_saturation_keeps_vertical_acceleration_first():
    hover, g = 0.5, 9.81
    tilt_max = math.radians(45.0)
    tx, _, tz = acceleration_to_thrust(50.0, 0.0, 5.0, hover, 0.12, 1.0, tilt_max, g)
    assert tz == pytest.approx(hover * (5.0 + g) / g)
    assert math.hypot(tx, tz) == pytest.approx(1.0)  # horizontal gets what is left
    tx, _, tz = acceleration_to_thrust(50.0, 0.0, 30.0, hover, 0.12, 1.0, tilt_max, g)
    assert (tx, tz) == (0.0, 1.0)
    tx, _, tz = acceleration_to_thrust(0.0, 0.0, -50.0, hover, 0.12, 1.0, tilt_max, g)
    assert tz == pytest.approx(0.12) and tx == 0.0  # never below MPC_THR_MIN, never inverted


def test_position_step_converges_like_px4():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.position[0] = [1.0, 0.0, 1.0]
    log = _fly(plant, 8.0)
    x = log["p"][:, 0]
    # A raw 1 m step through PX4's default gains overshoots ≈ 11 % (the linear model of the
    # cascade gives 11–14 %); PX4 would do the same without its trajectory generator.
    assert x.max() < 1.15
    assert _first_time(log, x > 0.9) < 2.5
    assert abs(x[-1] - 1.0) < 0.02
    assert np.abs(log["p"][:, 2] - 1.0).max() < 0.05


def test_velocity_setpoint_is_tracked():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.velocity[0] = [0.0, -1.0, 0.0]
    log = _fly(plant, 5.0)
    vy = log["v"][:, 1]
    assert _first_time(log, vy < -0.9) < 1.5
    assert vy.min() > -1.1
    assert abs(vy[-1] + 1.0) < 0.05
    assert np.abs(log["p"][:, 2] - 1.0).max() < 0.02


def test_yaw_rate_command_is_tracked_while_holding_position():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.position[0] = [0.0, 0.0, 1.0]
    plant.setpoint.yaw_rate[0] = 1.0
    log = _fly(plant, 3.0)
    assert _first_time(log, log["yaw_rate"] > 0.9) < 0.3
    assert log["yaw_rate"][-100:].mean() == pytest.approx(1.0, abs=0.03)
    heading_gain = np.unwrap(log["yaw"])[-1] - log["yaw"][0]
    assert heading_gain == pytest.approx(3.0, abs=0.25)
    assert np.abs(log["p"] - [0.0, 0.0, 1.0]).max() < 0.02


def test_yaw_setpoint_is_tracked_counter_clockwise():
    plant = _spawn([0.0, 0.0, 1.0], yaws=[3.0])
    plant.setpoint.position[0] = [0.0, 0.0, 1.0]
    plant.setpoint.yaw[0] = -3.0  # shortest way is +0.28 rad through ±π
    log = _fly(plant, 3.0)
    assert np.all(np.diff(np.unwrap(log["yaw"])) > -1e-3)
    assert math.remainder(log["yaw"][-1] + 3.0, 2.0 * math.pi) == pytest.approx(0.0, abs=0.01)


def test_parameter_change_affects_only_that_vehicle():
    plant = _spawn([[0.0, 0.0, 5.0], [5.0, 0.0, 5.0]])
    before = plant.flight_params[1].copy()
    plant.set_flight_param(0, "MPC_TILTMAX_AIR", 10.0)
    np.testing.assert_array_equal(plant.flight_params[1], before)
    assert plant.flight_params[0, COL_TILT_MAX] == pytest.approx(math.radians(10.0))
    plant.setpoint.acceleration = np.array([[50.0, 0.0, 0.0]] * 2)
    tilts = []
    for _ in range(80):
        plant.step(DT, np.zeros((2, 3)))
        tilts.append(plant.tilt.copy())
    tilts = np.degrees(np.array(tilts))
    assert tilts[:, 0].max() < 10.5
    assert tilts[-1, 1] > 43.0


def test_px4_parameter_names_and_units():
    column, value = px4_to_column("MPC_TILTMAX_AIR", 30.0)
    assert column == COL_TILT_MAX and value == pytest.approx(math.radians(30.0))
    assert column_to_px4("MPC_TILTMAX_AIR", value) == pytest.approx(30.0)
    assert px4_to_column("MPC_XY_P", 0.5)[1] == 0.5
    with pytest.raises(KeyError):
        px4_to_column("NOT_A_PARAM", 1.0)
    defaults = FlightControlParams()
    assert (defaults.xy_p, defaults.z_p, defaults.xy_vel_p, defaults.z_vel_p) == (
        0.95,
        1.0,
        1.8,
        4.0,
    )


def test_descent_lands_and_stays_landed():
    plant = _spawn([0.0, 0.0, 2.0])
    plant.setpoint.velocity[0] = [0.0, 0.0, -0.7]
    log = _fly(plant, 5.0)
    touchdown = _first_time(log, log["landed"])
    assert 2.5 < touchdown < 3.5  # 2 m at 0.7 m/s
    assert log["landed"][log["t"] >= touchdown].all()
    assert log["p"][:, 2].min() >= 0.0 and plant.position[0, 2] == 0.0
    assert plant.thrust[0] < 0.3 * plant.params.weight  # back at idle


def test_takeoff_from_the_ground_to_a_position():
    plant = _spawn([0.0, 0.0, 0.0])
    plant.armed[0] = True
    plant.setpoint.position[0] = [0.0, 0.0, 1.0]
    log = _fly(plant, 7.0)
    assert not log["landed"][-1]
    assert abs(log["p"][-1, 2] - 1.0) < 0.03
    assert log["p"][:, 2].max() < 1.2


def test_on_the_ground_px4_gives_zero_thrust_until_the_setpoint_asks_to_go_up():
    """PX4's take-off gate (mc_pos_control Takeoff): a downward or zero acceleration setpoint
    keeps an armed, landed vehicle at idle; any upward one (here 0.2 m/s^2) starts the ramp."""
    plant = _spawn([0.0, 0.0, 0.0])
    plant.armed[0] = True
    plant.setpoint.acceleration[0] = [1.0, 0.0, -2.0]
    log = _fly(plant, 1.0)
    assert log["landed"].all() and plant.position[0, 2] == 0.0
    assert log["thrust"].max() < 0.3 * plant.params.weight
    plant.setpoint.acceleration[0] = [0.0, 0.0, 0.2]
    log = _fly(plant, 4.0)
    assert not log["landed"][-1] and plant.position[0, 2] > 0.3


def test_takeoff_ramp_limits_tilt_to_mpc_tiltmax_lnd():
    """Below flight state (MPC_TKO_RAMP_T = 3 s) the tilt is held to MPC_TILTMAX_LND (12 deg),
    then MPC_TILTMAX_AIR applies."""
    plant = _spawn([0.0, 0.0, 0.0])
    plant.armed[0] = True
    plant.setpoint.acceleration[0] = [6.0, 0.0, 1.0]
    log = _fly(plant, 4.5)
    ramp = log["t"] < 2.9
    assert np.degrees(log["tilt"][ramp]).max() < 13.0
    assert np.degrees(log["tilt"][log["t"] > 4.0]).max() > 25.0


def test_all_nan_setpoint_holds_where_it_was_released():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.velocity[0] = [1.0, 0.0, 0.0]
    _fly(plant, 1.0)
    release = plant.position[0].copy()
    plant.setpoint.clear(0)
    log = _fly(plant, 6.0)
    np.testing.assert_allclose(log["p"][-1], release, atol=0.05)
    assert np.isfinite(log["p"]).all()


def test_incomplete_setpoint_is_treated_as_hold():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.velocity[0] = [1.0, 1.0, np.nan]  # no vertical component at all
    log = _fly(plant, 2.0)
    assert np.abs(log["p"] - [0.0, 0.0, 1.0]).max() < 0.01


def test_nan_yaw_keeps_heading_during_translation():
    plant = _spawn([0.0, 0.0, 1.0], yaws=[1.2])
    plant.setpoint.position[0] = [2.0, -1.0, 1.5]
    log = _fly(plant, 4.0)
    assert np.abs(log["yaw"] - 1.2).max() < 0.02


def test_acceleration_feed_forward_axis_mix():
    """Velocity on x and y, acceleration only on z: z passes straight through."""
    plant = _spawn([0.0, 0.0, 5.0])
    plant.setpoint.velocity[0] = [0.5, 0.0, np.nan]
    plant.setpoint.acceleration[0] = [np.nan, np.nan, 1.0]
    log = _fly(plant, 1.0)
    early = (log["t"] > 0.15) & (log["t"] < 0.5)  # before climb-rate drag (≈ 0.15 m/s² per m/s)
    assert log["a"][early, 2].mean() == pytest.approx(1.0, abs=0.1)
    assert log["v"][-1, 0] == pytest.approx(0.5, abs=0.1)


def test_reset_controller_and_disarm_clear_state():
    plant = _spawn([0.0, 0.0, 1.0])
    plant.setpoint.velocity[0] = [1.0, 0.0, 0.0]
    _fly(plant, 1.0)
    plant.reset_controller(0)
    log = _fly(plant, 1.0)
    assert np.isfinite(log["p"]).all() and log["p"][-1, 2] > 0.9
    with pytest.raises(ValueError):
        plant.step(0.0105, np.zeros((1, 3)))
