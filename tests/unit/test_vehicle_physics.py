"""Rigid-body physics of the micro-quadrotor: hover, free fall, ground, signs, drag, energy."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl_bridge.flight_control.mixer import mix_quad_x, rotor_speed_for_thrust
from sitl_bridge.vehicle.dynamics import (
    QUAT,
    RATE,
    ROTOR,
    STATE_SIZE,
    VEL,
    rk4_step,
    rotation_matrix,
    state_derivative,
)
from sitl_bridge.vehicle.params import IDX_ARM_MOMENT, IDX_KAPPA, IDX_MASS, QuadrotorParams
from sitl_bridge.vehicle.plant import SixDofPlant

NO_WIND = np.zeros((1, 3))


def _spawn(z: float = 1.0, yaw: float = 0.0, params: QuadrotorParams | None = None) -> SixDofPlant:
    plant = SixDofPlant(1, params=params)
    plant.reset(np.array([[0.0, 0.0, z]]), np.array([yaw]))
    return plant


def _fly(plant: SixDofPlant, seconds: float, wind: np.ndarray = NO_WIND) -> dict[str, np.ndarray]:
    """Step in 10 ms control periods, recording vehicle 0."""
    rows: dict[str, list] = {"t": [], "p": [], "v": [], "a": [], "landed": [], "tilt": []}
    for _ in range(round(seconds / 0.01)):
        plant.step(0.01, wind)
        rows["t"].append(plant.time)
        rows["p"].append(plant.position[0].copy())
        rows["v"].append(plant.velocity[0].copy())
        rows["a"].append(plant.acceleration[0].copy())
        rows["landed"].append(bool(plant.landed[0]))
        rows["tilt"].append(float(plant.tilt[0]))
    return {key: np.array(value) for key, value in rows.items()}


def _integrate(x: np.ndarray, cmd: np.ndarray, vp: np.ndarray, seconds: float, h: float = 1e-3):
    k, tmp, acc = np.zeros(STATE_SIZE), np.zeros(STATE_SIZE), np.zeros(STATE_SIZE)
    for _ in range(round(seconds / h)):
        rk4_step(x, cmd[0], cmd[1], cmd[2], cmd[3], 0.0, 0.0, 0.0, vp, h, k, tmp, acc)
    return x


def _level_state(z: float, rotor_speed: float = 0.0) -> np.ndarray:
    x = np.zeros(STATE_SIZE)
    x[2] = z
    x[QUAT] = 1.0
    x[ROTOR : ROTOR + 4] = rotor_speed
    return x


def test_params_derived_values_and_flat_array():
    p = QuadrotorParams()
    assert p.thrust_to_weight == pytest.approx(2.0, abs=0.01)
    assert p.hover_thrust_fraction == pytest.approx(0.5, abs=0.005)
    assert 4.0 * p.thrust_coefficient * p.hover_rotor_speed**2 == pytest.approx(p.weight)
    assert p.arm_moment == pytest.approx(0.058 / math.sqrt(2.0))
    vp = p.as_array()
    assert vp[IDX_MASS] == 0.060 and vp[IDX_ARM_MOMENT] == pytest.approx(0.0410, abs=1e-4)
    with pytest.raises(ValueError):
        QuadrotorParams(mass=-1.0)


def test_hover_equilibrium_with_zero_acceleration_setpoint():
    plant = _spawn(1.0)
    plant.setpoint.acceleration[0] = 0.0
    log = _fly(plant, 5.0)
    assert np.abs(log["p"] - [0.0, 0.0, 1.0]).max() < 0.03
    hover = plant.params.hover_rotor_speed
    np.testing.assert_allclose(plant.rotor_speeds[0], hover, rtol=0.01)
    assert plant.thrust[0] == pytest.approx(plant.params.weight, rel=0.01)
    assert not plant.landed[0]


def test_hover_estimate_error_is_absorbed_by_position_hold():
    """MPC_THR_HOVER 10 % low: the vertical integrator must make up for it."""
    plant = _spawn(1.0)
    plant.set_flight_param(0, "MPC_THR_HOVER", 0.9 * plant.params.hover_thrust_fraction)
    log = _fly(plant, 8.0)
    assert log["p"][:, 2].min() > 0.8  # measured sag 0.15 m before the integrator catches up
    assert abs(log["p"][-1, 2] - 1.0) < 0.015


def test_free_fall_when_disarmed():
    plant = _spawn(30.0)
    plant.armed[0] = False
    log = _fly(plant, 1.0)
    late = log["t"] > 0.4  # rotors have spun down (τ_m = 0.03 s)
    np.testing.assert_allclose(log["a"][late], [[0.0, 0.0, -9.81]] * late.sum(), atol=1e-3)
    drop = 30.0 - log["p"][-1, 2]
    ideal = 0.5 * 9.81 * 1.0**2
    # Spinning-down rotors cost about g τ_m / 2 of speed: a little less than the ideal drop.
    assert ideal - 0.3 < drop < ideal
    assert np.all(plant.rotor_speeds[0] < 1.0)


def test_ground_contact_no_sinking_and_landed_flag():
    plant = _spawn(2.0)
    plant.armed[0] = False
    log = _fly(plant, 2.0)
    assert log["p"][:, 2].min() >= 0.0
    assert plant.position[0, 2] == 0.0
    assert plant.landed[0]
    np.testing.assert_allclose(plant.velocity[0], 0.0, atol=1e-12)
    assert plant.tilt[0] < 1e-9
    assert not log["landed"][: round(0.5 / 0.01)].any()  # still falling at 0.5 s


def test_armed_idle_on_ground_stays_put_even_in_wind():
    plant = _spawn(0.0, yaw=0.7)
    assert plant.landed[0] and not plant.armed[0]
    plant.armed[0] = True
    log = _fly(plant, 3.0, wind=np.array([[2.0, -1.0, 0.0]]))
    np.testing.assert_allclose(log["p"], 0.0, atol=1e-12)
    assert all(log["landed"])
    assert plant.yaw[0] == pytest.approx(0.7)
    assert 0.0 < plant.thrust[0] < 0.2 * plant.params.weight  # spinning at idle


def _torque_response(tau: tuple[float, float, float]) -> np.ndarray:
    """Angular acceleration at hover after the motors have settled on the mixer's command."""
    params = QuadrotorParams()
    vp = params.as_array()
    f_max = params.max_motor_thrust
    forces = mix_quad_x(params.weight, *tau, 0.0, f_max, vp[IDX_ARM_MOMENT], vp[IDX_KAPPA])[:4]
    cmd = [rotor_speed_for_thrust(f, params.thrust_coefficient) for f in forces]
    x = _level_state(1.0)
    x[ROTOR : ROTOR + 4] = cmd
    dx = np.zeros(STATE_SIZE)
    state_derivative(x, *cmd, 0.0, 0.0, 0.0, vp, dx)
    return dx[RATE : RATE + 3]


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_mixer_and_dynamics_agree_on_torque_signs(axis):
    params = QuadrotorParams()
    inertia = np.array([params.inertia_xx, params.inertia_yy, params.inertia_zz])
    tau = [0.0, 0.0, 0.0]
    tau[axis] = 1e-4
    response = _torque_response(tuple(tau))
    expected = np.zeros(3)
    expected[axis] = 1e-4 / inertia[axis]
    np.testing.assert_allclose(response, expected, rtol=1e-9, atol=1e-6)


def test_positive_yaw_torque_turns_counter_clockwise():
    assert _torque_response((0.0, 0.0, 5e-5))[2] > 0.0  # +z up: counter-clockwise from above


def test_positive_roll_lifts_left_side_and_pushes_right():
    params = QuadrotorParams()
    vp = params.as_array()
    hover = params.hover_rotor_speed
    x = _level_state(10.0, hover)
    x[RATE] = 1.0  # roll right-hand about forward
    _integrate(x, np.full(4, hover), vp, 0.2)
    r = rotation_matrix(*x[QUAT : QUAT + 4])
    assert r[7] > 0.1  # body y (left) now points up
    assert x[VEL + 1] < -0.05  # thrust tilted towards world -y (right)


def _world_angular_momentum(x: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    r = np.array(rotation_matrix(*x[QUAT : QUAT + 4])).reshape(3, 3)
    body = np.array([params.inertia_xx, params.inertia_yy, params.inertia_zz]) * x[RATE : RATE + 3]
    spin = x[ROTOR] + x[ROTOR + 1] - x[ROTOR + 2] - x[ROTOR + 3]
    body[2] += params.rotor_inertia * spin
    return r @ body


def test_angular_momentum_is_conserved_with_gyroscopic_rotors():
    """Torque-free tumbling with unequal spinning rotors: world angular momentum is constant.

    Catches a wrong sign of ω × Jω, of the rotor gyroscopic term or of the spin-up reaction.
    """
    params = replace(QuadrotorParams(), thrust_coefficient=1e-30, drag_xy=0.0, drag_z=0.0)
    vp = params.as_array()
    x = _level_state(0.0)
    x[ROTOR : ROTOR + 4] = [3000.0, 2500.0, 1000.0, 500.0]
    x[RATE : RATE + 3] = [3.0, -2.0, 1.0]
    h0 = _world_angular_momentum(x, params)
    _integrate(x, np.array([3000.0, 2500.0, 1000.0, 500.0]), vp, 1.0)
    np.testing.assert_allclose(_world_angular_momentum(x, params), h0, rtol=1e-7)
    # Spinning the rotors up and down must move the body the other way.
    _integrate(x, np.array([500.0, 800.0, 3000.0, 100.0]), vp, 0.5)
    np.testing.assert_allclose(_world_angular_momentum(x, params), h0, rtol=1e-7)


def test_steady_wind_pushes_vehicle_downwind():
    plant = _spawn(1.0)
    plant.setpoint.acceleration[0] = 0.0
    log = _fly(plant, 2.0, wind=np.array([[2.0, 0.0, 0.0]]))
    params = plant.params
    drag = 4.0 * params.hover_rotor_speed * params.drag_xy * 2.0 / params.mass
    assert log["a"][0, 0] == pytest.approx(drag, rel=0.05)  # ≈ 0.28 m/s² at hover
    assert log["p"][-1, 0] > 0.3 and 0.0 < log["v"][-1, 0] < 2.0
    assert np.abs(log["p"][:, 1]).max() < 1e-9
    assert np.abs(log["p"][:, 2] - 1.0).max() < 0.02


def test_ballistic_energy_is_conserved_with_rotors_stopped():
    vp = QuadrotorParams().as_array()
    x = _level_state(10.0)
    x[VEL : VEL + 3] = [1.0, -2.0, 3.0]
    energy = 0.5 * np.sum(x[VEL : VEL + 3] ** 2) + 9.81 * x[2]
    _integrate(x, np.zeros(4), vp, 1.0)
    assert 0.5 * np.sum(x[VEL : VEL + 3] ** 2) + 9.81 * x[2] == pytest.approx(energy, rel=1e-12)
    np.testing.assert_allclose(x[:3], [1.0, -2.0, 10.0 + 3.0 - 0.5 * 9.81], rtol=1e-12)
