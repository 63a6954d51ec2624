"""Build the simulated world of a fleet file: its plant and its wind.

Shared by ``fleet sim`` and ``sitl-bridge`` so both fly the same vehicles in the same air.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.config import FleetConfig
from sitl_bridge.config import PlantKind, SimulationConfig, WindModel
from sitl_bridge.flight_control.params import PX4_PARAM_NAMES
from sitl_bridge.vehicle.contract import Plant
from sitl_bridge.vehicle.params import QuadrotorParams
from sitl_bridge.wind.field import CalmAir, VonKarmanWind, WindField
from sitl_bridge.wind.mil_spec import mean_wind_speed, turbulence_at, w20_for


def airframe(sim: SimulationConfig) -> QuadrotorParams:
    return QuadrotorParams(**sim.airframe)


def build_plant(
    config: FleetConfig, sim: SimulationConfig, plant: PlantKind | None = None
) -> Plant:
    """A plant for every vehicle of the fleet, reset to the configured initial states.

    ``PlantKind.SIX_DOF`` gives a :class:`~sitl_bridge.vehicle.plant.SixDofPlant` (what the
    bridge asks for and relies on); either kind satisfies the :class:`Plant` contract.
    """
    kind = plant or sim.sim.plant
    n = len(config.vehicles)
    model: Plant
    if kind is PlantKind.REDUCED:
        from sitl_bridge.vehicle.reduced import ReducedPlant

        model = ReducedPlant(n, airframe(sim))
    else:
        from sitl_bridge.vehicle.plant import SixDofPlant

        model = SixDofPlant(n, airframe(sim), physics_hz=sim.sim.physics_hz)
        _apply_flight_params(model, sim.sitl.params)
    initial = np.array([v.initial for v in config.vehicles])
    model.reset(initial[:, :3], initial[:, 3])
    return model


def _apply_flight_params(model, params: dict[str, float]) -> None:
    """``[sitl.params]`` that the PX4-like cascade models (MPC_TILTMAX_LND, MC_*...) on every
    vehicle, so ``fleet sim`` flies the same autopilot parameters as the bridge, which applies
    them through its PX4 parameter store at boot."""
    for name, value in params.items():
        if name.upper() in PX4_PARAM_NAMES:
            for i in range(model.n):
                model.set_flight_param(i, name, value)


def build_wind(config: FleetConfig, sim: SimulationConfig, seed_offset: int = 0) -> WindField:
    w = sim.wind
    n = len(config.vehicles)
    if w.model is WindModel.NONE:
        return CalmAir()
    turbulence = turbulence_at(w.reference_altitude_m, w.intensity)
    if w.sigma_m_s is not None:
        su, sv, sw = w.sigma_m_s
        turbulence = dataclasses.replace(turbulence, sigma_u=su, sigma_v=sv, sigma_w=sw)
    if w.scale_length_m is not None:
        lu, lv, lw = w.scale_length_m
        turbulence = dataclasses.replace(turbulence, length_u=lu, length_v=lv, length_w=lw)
    mean = w.mean_speed_m_s
    if mean is None:
        mean = mean_wind_speed(w.reference_altitude_m, w20_for(w.intensity))
    return VonKarmanWind(
        n_vehicles=n,
        turbulence=turbulence,
        mean_speed_m_s=mean,
        mean_from_deg=w.mean_from_deg,
        start_s=min(w.start_s, config.mission.duration_s),
        ramp_s=w.ramp_s,
        shared=w.shared_field,
        seed=w.seed + seed_offset,
        duration_s=config.mission.duration_s + 1.0,
        extent_m=_fleet_extent(config),
    )


def _fleet_extent(config: FleetConfig) -> float:
    """How far from the origin any vehicle can plausibly be, with margin."""
    initial = np.array([v.initial[:3] for v in config.vehicles])
    reach = float(np.abs(initial).max()) if len(initial) else 0.0
    for seg in config.mission.segments:
        for name in ("size_m", "position_m"):
            if hasattr(seg, name):
                reach += float(np.abs(np.asarray(getattr(seg, name))).max())
    for f in config.mission.formations:
        reach = max(reach, float(np.abs(np.array(list(f.offsets.values()))).max()) + reach)
    return 2.0 * reach + 20.0
