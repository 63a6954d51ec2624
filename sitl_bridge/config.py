"""The simulator's own sections of a fleet file: ``[sim]``, ``[wind]`` and ``[airframe]``.

Kept apart from :mod:`companion.config` so a companion computer never needs to know about the
simulated world, while ``fleet check`` still validates every key of the file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import StrEnum

from companion.config import ConfigError, FleetConfig, TableReader


class PlantKind(StrEnum):
    SIX_DOF = "six_dof"
    """Rigid body, rotors, PX4-like cascade (the default)."""
    REDUCED = "reduced"
    """The paper's reduced tracking model (eqs. 10-13): ideal attitude, double integrator."""


class WindModel(StrEnum):
    NONE = "none"
    VON_KARMAN = "von_karman"


@dataclass(frozen=True)
class SimSection:
    plant: PlantKind = PlantKind.SIX_DOF
    """Which plant ``fleet sim`` flies."""
    physics_hz: float = 1000.0
    """Rigid-body integration and rate-loop frequency."""
    record_hz: float = 50.0
    """Rows per vehicle per second in ``states.csv``."""
    settle_s: float = 10.0
    """Steady-state metrics (``*_rms_m``) skip the first ``settle_s`` seconds of convergence."""
    airborne_altitude_m: float = 0.05
    """A vehicle counts as airborne above this height (separation is scored only then)."""
    state_noise_m: float = 0.0
    """Standard deviation of white position noise added to what controllers see (0 = truth)."""
    seed: int = 0
    """Seed for everything random in a run that ``[wind]`` does not seed itself."""


@dataclass(frozen=True)
class WindSection:
    model: WindModel = WindModel.NONE
    """``von_karman`` or ``none``."""
    start_s: float = 0.0
    """Mission time the wind switches on (the paper: 45 s)."""
    ramp_s: float = 0.0
    """Fade-in time of the mean wind and gusts (0 = a step, as the paper)."""
    intensity: str = "light"
    """MIL-F-8785C level ``light`` | ``moderate`` | ``severe`` (W20 = 15 / 30 / 45 kt)."""
    sigma_m_s: tuple[float, float, float] | None = None
    """Explicit gust intensities (u, v, w), overriding ``intensity``."""
    scale_length_m: tuple[float, float, float] | None = None
    """Explicit scale lengths (L_u, L_v, L_w), MIL-F-8785C convention, overriding altitude."""
    mean_speed_m_s: float | None = None
    """Mean wind at the vehicles; None = the MIL log profile of the intensity's W20."""
    mean_from_deg: float = 270.0
    """Compass direction the mean wind blows from (0 = north, 90 = east)."""
    reference_altitude_m: float = 1.5
    """Altitude at which scale lengths and intensities are evaluated for the fleet's field."""
    shared_field: bool = True
    """One frozen field advected past the whole fleet (correlated gusts) vs one per vehicle."""
    seed: int = 2025
    """Seed of the turbulence (same seed -> same gusts)."""


@dataclass(frozen=True)
class SimulationConfig:
    sim: SimSection
    wind: WindSection
    airframe: dict[str, float]
    """Overrides of :class:`sitl_bridge.vehicle.params.QuadrotorParams` fields."""


def load_simulation_config(config: FleetConfig) -> SimulationConfig:
    tables = config.subsystem_tables
    return SimulationConfig(
        _sim(TableReader(tables.get("sim", {}), "sim")),
        _wind(TableReader(tables.get("wind", {}), "wind")),
        _airframe(TableReader(tables.get("airframe", {}), "airframe")),
    )


def _sim(r: TableReader) -> SimSection:
    d = SimSection()
    plant = PlantKind(r.string("plant", d.plant.value, choices=[p.value for p in PlantKind]))
    physics = r.number("physics_hz", d.physics_hz, minimum=200.0, maximum=5000.0)
    out = SimSection(
        plant=plant,
        physics_hz=physics,
        record_hz=r.number("record_hz", d.record_hz, positive=True, maximum=physics),
        settle_s=r.number("settle_s", d.settle_s, non_negative=True),
        airborne_altitude_m=r.number("airborne_altitude_m", d.airborne_altitude_m, positive=True),
        state_noise_m=r.number("state_noise_m", d.state_noise_m, non_negative=True),
        seed=r.integer("seed", d.seed, minimum=0),
    )
    r.done()
    return out


def _wind(r: TableReader) -> WindSection:
    d = WindSection()
    model = WindModel(r.string("model", d.model.value, choices=[m.value for m in WindModel]))
    out = WindSection(
        model=model,
        start_s=r.number("start_s", d.start_s, non_negative=True),
        ramp_s=r.number("ramp_s", d.ramp_s, non_negative=True),
        intensity=r.string("intensity", d.intensity, choices=["light", "moderate", "severe"]),
        sigma_m_s=r.vector("sigma_m_s", 3, None, non_negative=True),  # type: ignore[arg-type]
        scale_length_m=r.vector("scale_length_m", 3, None, positive=True),  # type: ignore[arg-type]
        mean_speed_m_s=r.number("mean_speed_m_s", None, non_negative=True),
        mean_from_deg=r.number("mean_from_deg", d.mean_from_deg, minimum=-360.0, maximum=360.0),
        reference_altitude_m=r.number(
            "reference_altitude_m", d.reference_altitude_m, positive=True
        ),
        shared_field=r.boolean("shared_field", d.shared_field),
        seed=r.integer("seed", d.seed, minimum=0),
    )
    r.done()
    return out


def _airframe(r: TableReader) -> dict[str, float]:
    from sitl_bridge.vehicle.params import QuadrotorParams  # plain dataclass, no numba

    names = [f.name for f in dataclasses.fields(QuadrotorParams)]
    out = {}
    for name in names:
        if r.has(name):
            out[name] = r.number(name, positive=True)
    try:
        r.done()
    except ConfigError as exc:
        raise ConfigError(f"{exc}; airframe keys are QuadrotorParams fields") from None
    try:
        QuadrotorParams(**out)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"airframe: {exc}") from None
    return out
