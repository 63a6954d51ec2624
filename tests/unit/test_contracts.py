"""Every plant satisfies the Plant contract and every wind the WindField contract, in behaviour too.

The Protocols (sitl_bridge/vehicle/contract.py, sitl_bridge/wind/field.py) are what ``fleet sim``
and the world are written against; a runtime ``isinstance`` only sees names, so each
implementation is also stepped and its arrays checked for the shapes the contract promises.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from sitl_bridge.vehicle.contract import Plant, PlantSetpoints
from sitl_bridge.vehicle.plant import SixDofPlant
from sitl_bridge.vehicle.reduced import ReducedPlant
from sitl_bridge.wind.field import CalmAir, VonKarmanWind, WindField
from sitl_bridge.wind.mil_spec import turbulence_at

N = 3


def _plants():
    return [SixDofPlant(N), ReducedPlant(N)]


def _winds():
    return [
        CalmAir(),
        VonKarmanWind(
            n_vehicles=N,
            turbulence=turbulence_at(10.0, "light"),
            mean_speed_m_s=3.0,
            mean_from_deg=90.0,
            start_s=0.0,
            duration_s=5.0,
            extent_m=20.0,
        ),
        VonKarmanWind(
            n_vehicles=N,
            turbulence=turbulence_at(10.0, "moderate"),
            mean_speed_m_s=0.0,
            mean_from_deg=0.0,
            start_s=0.0,
            shared=False,
            duration_s=5.0,
            extent_m=20.0,
        ),
    ]


def _same_parameters(implementation, protocol) -> bool:
    names = list(inspect.signature(protocol).parameters)
    return list(inspect.signature(implementation).parameters)[: len(names)] == names


@pytest.mark.parametrize("plant", _plants(), ids=lambda p: type(p).__name__)
def test_each_plant_satisfies_the_plant_contract(plant):
    assert isinstance(plant, Plant)
    assert isinstance(plant.setpoint, PlantSetpoints)
    for method in ("reset", "step"):
        assert _same_parameters(getattr(type(plant), method), getattr(Plant, method)), method

    start = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    plant.reset(start, np.array([0.0, 1.0, -1.0]))
    np.testing.assert_array_equal(plant.position, start)
    assert plant.landed.shape == (N,) and plant.landed.all()
    plant.armed = np.ones(N, dtype=bool)
    plant.setpoint.acceleration = np.tile([0.5, 0.0, 1.0], (N, 1))
    plant.setpoint.yaw_rate = np.full(N, 0.2)
    for _ in range(50):
        plant.step(0.01, np.zeros((N, 3)))
    for name, shape in [
        ("position", (N, 3)),
        ("velocity", (N, 3)),
        ("yaw", (N,)),
        ("yaw_rate", (N,)),
        ("tilt", (N,)),
        ("landed", (N,)),
    ]:
        value = np.asarray(getattr(plant, name))
        assert value.shape == shape, name
        assert np.isfinite(value.astype(float)).all(), name
    assert (plant.position[:, 2] > 0.0).all()  # it climbed on the commanded acceleration
    assert (plant.velocity[:, 0] > 0.0).all()
    assert not plant.landed.any()


def test_a_plant_without_tilt_does_not_satisfy_the_contract():
    """The contract is not vacuous: ``fleet sim`` reads tilt without asking first."""

    class NoTilt:
        armed = setpoint = position = velocity = yaw = yaw_rate = landed = None

        def reset(self, positions, yaws): ...

        def step(self, dt, wind): ...

    assert not isinstance(NoTilt(), Plant)


@pytest.mark.parametrize("wind", _winds(), ids=lambda w: type(w).__name__)
def test_each_wind_satisfies_the_wind_contract(wind):
    assert isinstance(wind, WindField)
    assert _same_parameters(type(wind).sample, WindField.sample)
    rng = np.random.default_rng(4)
    positions = rng.uniform(-5.0, 5.0, (N, 3))
    velocities = rng.normal(0.0, 1.0, (N, 3))
    for k in range(20):
        air = wind.sample(0.1 * k, positions, velocities)
        assert air.shape == (N, 3)
        assert np.isfinite(air).all()
