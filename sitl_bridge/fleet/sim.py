"""``fleet sim``: the whole fleet in one process, physics and controllers in one loop.

No sockets and no clocks: each 1/rate_hz step reads the plant, runs the *same*
:class:`FormationContainmentController` the companions run, passes its accelerations through the
*same* :class:`SafetyFilter` (unless ``[safety] filter = "off"``), samples the wind and advances
the plant. Followers see the leaders' last commands as their broadcast accelerations, one control
step old, as they would over the mesh; what is broadcast is the filtered command. The filters
hear states one tick old (:mod:`sitl_bridge.fleet.hearing`), over a lossy mesh with
``[sim] mesh_loss``; ``[sim] silent_vehicle`` kills one companion (:mod:`sitl_bridge.fleet.silent`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import (
    ConfigError,
    ControllerKind,
    ControllerSection,
    FleetConfig,
    build_graph,
    build_mission,
)
from companion.control.actuation import drag_compensated
from companion.control.formation_containment import FleetState, FormationContainmentController
from companion.control.safety import FilterKind, SafetyFilter
from companion.control.step import ControlStep, StepResult
from companion.safety_settings import parse_safety_section
from sitl_bridge.config import PlantKind, SimulationConfig
from sitl_bridge.fleet.hearing import CompanionViews, SharedView
from sitl_bridge.fleet.record import FlightRecord
from sitl_bridge.fleet.silent import dead_companion
from sitl_bridge.vehicle.contract import Plant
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
    """The fleet's safety filter, or None with ``[safety] filter = "off"``; the simulator's
    ticks are exact, so a broadcast command is known to hold for one period."""
    settings = parse_safety_section(config, exact_ticks=True)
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
    section = _section(config, options)
    kind = options.controller or section.kind
    plant_kind = options.plant or sim.sim.plant
    mission = build_mission(config)
    controller = FormationContainmentController(build_graph(config), mission, section, kind=kind)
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
    state, broadcast = FleetState.zeros(n), np.zeros((n, 4))
    plant.armed = np.ones(n, dtype=bool)
    dead = dead_companion(config, sim, plant_kind)
    heard = _hearing(config, sim, pipeline, dead, dt)

    wall_start = time.perf_counter()
    for k in range(steps + 1):
        t = k * dt
        _gather(state, plant, broadcast, rng, sim.sim.state_noise_m)
        out = pipeline.law(t, state, dt)
        step = heard.command(t, out, state, broadcast)
        if dead is not None:
            dead.silence(t, broadcast, step.command)
        broadcast[...] = step.command
        heard.after(t, state, step.command)
        air = wind.sample(t, plant.position, plant.velocity)
        if k % record_every == 0:
            _record(record, t, plant, step, air)
            if progress is not None:
                progress(t, duration)
        if k == steps:
            break
        _deliver(plant, step, section, dead, t, dt)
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


def _deliver(plant: Plant, step: StepResult, section, dead, t: float, dt: float) -> None:
    """This tick's setpoints; a dead companion's autopilot flies its own (``fleet/silent.py``)."""
    plant.setpoint.acceleration = _setpoint(step.acceleration, plant.velocity, section)
    plant.setpoint.yaw_rate = step.yaw_rate
    if dead is not None:
        dead.fly(t, plant, dt)


def _hearing(config, sim: SimulationConfig, pipeline: ControlStep, dead, dt: float):
    """The filters' view: shared and one tick old, or one per vehicle (``[sim] mesh_loss``,
    ``silent_vehicle``; :mod:`sitl_bridge.fleet.hearing`)."""
    n = len(config.vehicles)
    if pipeline.safety is None or (sim.sim.mesh_loss == 0.0 and dead is None):
        return SharedView(pipeline, n, dt)
    dies = np.full(n, np.inf)
    if dead is not None:
        dies[dead.index] = dead.from_s
    filters = [build_safety_filter(config) for _ in range(n)]
    rng = np.random.default_rng([sim.sim.seed, 1])  # apart from the state noise's stream
    return CompanionViews(filters, dt, sim.sim.mesh_loss, rng, dies)


def _section(config: FleetConfig, options: RunOptions) -> ControllerSection:
    """``[controller]`` with the run's override of ``collision_avoidance``."""
    if options.collision_avoidance is None:
        return config.controller
    return dataclasses.replace(config.controller, collision_avoidance=options.collision_avoidance)


def _gather(state: FleetState, plant: Plant, broadcast: np.ndarray, rng, noise: float) -> None:
    """What the law sees: the plant's states (position with the configured noise) and the
    commands every vehicle broadcast last step."""
    state.position[...] = plant.position
    if noise > 0.0:
        state.position += rng.normal(0.0, noise, state.position.shape)
    state.velocity[...] = plant.velocity
    state.yaw[...] = plant.yaw
    state.yaw_rate[...] = plant.yaw_rate
    state.acceleration[...] = broadcast


def _record(record: FlightRecord, t: float, plant: Plant, step: StepResult, air) -> None:
    """One row of the flight record: the plant, the law's internals, what was sent."""
    j, out = record.count, step.output
    record.t[j] = t
    record.position[j] = plant.position
    record.velocity[j] = plant.velocity
    record.yaw[j] = plant.yaw
    record.yaw_rate[j] = plant.yaw_rate
    record.desired[j] = out.desired
    record.error[j] = out.error
    record.sigma[j] = out.sigma
    record.gains[j] = out.gains
    record.command[j] = step.command
    record.yaw_rate_command[j] = out.yaw_rate
    record.saturated[j] = out.saturated.any(axis=1)
    record.wind[j] = air
    record.tilt[j] = plant.tilt
    if step.safety is not None:
        record.safety_intervened[j] = step.safety.intervened
        record.safety_correction[j] = step.safety.correction
        record.safety_fallback[j] = step.safety.infeasible
    record.count += 1


def _setpoint(acceleration: np.ndarray, velocity: np.ndarray, section) -> np.ndarray:
    """What each autopilot is asked for: the step's acceleration plus the airframe's known drag
    (:mod:`companion.control.actuation`), as a companion sends it; as-is without drag."""
    if not any(section.drag_per_s):
        return acceleration
    return np.stack(
        [
            drag_compensated(a, v, section.drag_per_s, section.limits)
            for a, v in zip(acceleration, velocity, strict=True)
        ]
    )
