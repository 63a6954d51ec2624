"""``fleet sim``: the whole fleet in one process, physics and controllers in one loop.

No sockets and no clocks: each 1/rate_hz step reads the plant, runs the *same*
:class:`FormationContainmentController` the companions run, passes its accelerations through the
*same* :class:`SafetyFilter` (unless ``[safety] filter = "off"``), samples the wind and advances
the plant. Followers see the leaders' last commands as their broadcast accelerations, one control
step old, as they would over the mesh; what is broadcast is the filtered command.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import ConfigError, ControllerKind, FleetConfig, build_graph, build_mission
from companion.control.formation_containment import FleetState, FormationContainmentController
from companion.control.safety import FilterKind, SafetyFilter
from companion.control.step import ControlStep
from companion.safety_settings import parse_safety_section
from sitl_bridge.config import PlantKind, SimulationConfig
from sitl_bridge.fleet.record import FlightRecord
from sitl_bridge.world import build_plant, build_wind


@dataclass(frozen=True)
class RunOptions:
    """What one in-process run varies from its config (for comparisons and sweeps)."""

    plant: PlantKind | None = None
    """Override ``[sim] plant``."""
    controller: ControllerKind | None = None
    """Override ``[controller] kind``."""
    collision_avoidance: bool | None = None
    """Override ``[controller] collision_avoidance``."""
    duration_s: float | None = None
    """Stop early (the mission is still evaluated on its own clock)."""


@dataclass
class SimResult:
    record: FlightRecord
    sim_time_s: float
    wall_time_s: float
    plant: PlantKind
    controller: ControllerKind
    collision_avoidance: bool
    safety_filter: FilterKind = FilterKind.OFF


def build_safety_filter(config: FleetConfig) -> SafetyFilter | None:
    """The fleet's safety filter, or None with ``[safety] filter = "off"``."""
    settings = parse_safety_section(config)
    if not settings.enabled:
        return None
    return SafetyFilter(settings, config.controller.limits, config.fleet.safety_distance_m)


def with_safety_filter(config: FleetConfig, kind: FilterKind | str) -> FleetConfig:
    """A copy of ``config`` whose ``[safety] filter`` is ``kind`` (the CLI's ``--safety``)."""
    tables = dict(config.subsystem_tables)
    tables["safety"] = {**tables.get("safety", {}), "filter": FilterKind(kind).value}
    return dataclasses.replace(config, subsystem_tables=tables)


def control_steps(config: FleetConfig, sim: SimulationConfig) -> int:
    """Physics steps per control step; the control period must be a whole number of them."""
    ratio = sim.sim.physics_hz / config.controller.rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"controller.rate_hz: {config.controller.rate_hz:g} Hz must divide sim.physics_hz "
            f"({sim.sim.physics_hz:g} Hz) evenly"
        )
    return round(ratio)


def simulate(
    config: FleetConfig,
    sim: SimulationConfig,
    options: RunOptions = RunOptions(),
    progress: Callable[[float, float], None] | None = None,
) -> SimResult:
    control_steps(config, sim)
    section = config.controller
    if options.collision_avoidance is not None:
        section = dataclasses.replace(section, collision_avoidance=options.collision_avoidance)
    kind = options.controller or section.kind
    plant_kind = options.plant or sim.sim.plant
    graph = build_graph(config)
    mission = build_mission(config)
    controller = FormationContainmentController(graph, mission, section, kind=kind)
    safety = build_safety_filter(config)
    pipeline = ControlStep(controller, safety, check=False)
    plant = build_plant(config, sim, plant_kind)
    wind = build_wind(config, sim)
    rng = np.random.default_rng(sim.sim.seed)

    n = len(config.vehicles)
    dt = 1.0 / section.rate_hz
    duration = min(options.duration_s or mission.duration_s, mission.duration_s)
    steps = round(duration / dt)
    record_every = max(1, round(section.rate_hz / sim.sim.record_hz))
    record = FlightRecord(
        config.ids, tuple(v.role.value for v in config.vehicles), steps // record_every + 1
    )
    state = FleetState.zeros(n)
    broadcast = np.zeros((n, 4))
    plant.armed = np.ones(n, dtype=bool)
    noise = sim.sim.state_noise_m
    # The filter sees what a companion hears: every state one control step old (the mesh
    # delivers the previous tick's packets), aged dt. With fresh states it would certify less
    # than a real fleet needs and the sim would flatter it (docs/safety.md).
    heard = FleetState.zeros(n)
    ages = np.full(n, dt)
    first = True

    wall_start = time.perf_counter()
    for k in range(steps + 1):
        t = k * dt
        state.position[...] = plant.position
        if noise > 0.0:
            state.position += rng.normal(0.0, noise, (n, 3))
        state.velocity[...] = plant.velocity
        state.yaw[...] = plant.yaw
        state.yaw_rate[...] = plant.yaw_rate
        state.acceleration[...] = broadcast
        out = pipeline.law(t, state, dt)
        if safety is not None:
            if first:
                heard.assign(state)
                first = False
            heard.acceleration[...] = broadcast
        step = pipeline.command(t, out, heard, ages)
        acceleration, command, info = step.acceleration, step.command, step.safety
        broadcast[...] = command
        if safety is not None:
            heard.assign(state)
        air = wind.sample(t, plant.position, plant.velocity)

        if k % record_every == 0:
            j = record.count
            record.t[j] = t
            record.position[j] = plant.position
            record.velocity[j] = plant.velocity
            record.yaw[j] = plant.yaw
            record.yaw_rate[j] = plant.yaw_rate
            record.desired[j] = out.desired
            record.error[j] = out.error
            record.sigma[j] = out.sigma
            record.gains[j] = out.gains
            record.command[j] = command
            record.yaw_rate_command[j] = out.yaw_rate
            record.saturated[j] = out.saturated.any(axis=1)
            record.wind[j] = air
            record.tilt[j] = plant.tilt
            if safety is not None:
                record.safety_intervened[j] = info.intervened
                record.safety_correction[j] = info.correction
                record.safety_fallback[j] = info.infeasible
            record.count += 1
            if progress is not None:
                progress(t, duration)
        if k == steps:
            break
        plant.setpoint.acceleration = acceleration
        plant.setpoint.yaw_rate = out.yaw_rate
        plant.step(dt, air)
    wall = time.perf_counter() - wall_start
    return SimResult(
        record.trimmed(),
        steps * dt,
        wall,
        plant_kind,
        kind,
        section.collision_avoidance,
        FilterKind.OFF if safety is None else FilterKind.CBF,
    )
