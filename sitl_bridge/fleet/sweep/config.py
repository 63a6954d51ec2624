"""``[safety.sweep]``: the ranges a Monte Carlo sweep draws its scenarios from.

Nested under ``[safety]`` because the fleet loader only passes known top-level tables through and
the sweep exists to measure the safety filter. Every range is ``[low, high]``, drawn uniformly.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from companion.config import ConfigError, FleetConfig, TableReader


class LeaderStart(StrEnum):
    CONFIGURED = "configured"
    """Leaders start within ``leader_jitter_m`` of their positions in the fleet file."""
    REGION = "region"
    """Leaders start anywhere in ``region_m``, like the followers."""


class Topology(StrEnum):
    FIXED = "fixed"
    """Every draw flies the fleet file's interaction graph."""
    RANDOM = "random"
    """Every draw flies a random leader-reachable graph (see ``min_target_spacing_m``)."""


@dataclass(frozen=True)
class SweepSettings:
    """What a sweep varies between draws; the rest of the fleet file stays as written."""

    region_m: tuple[float, float, float, float] = (-2.5, 2.5, -2.5, 2.5)
    """[x_min, x_max, y_min, y_max] of the ground area the vehicles start from, ENU m."""
    min_spacing_m: float = 0.4
    """Smallest centre distance between two starting vehicles, m (default in a fleet file: twice
    ``fleet.safety_distance_m``, so no run starts in collision)."""
    leader_start: LeaderStart = LeaderStart.CONFIGURED
    """Where leaders start: near their configured positions, or anywhere in the region."""
    leader_jitter_m: float = 0.3
    """Radius of the disc around each configured leader position its start is drawn in, m."""
    random_yaw: bool = True
    """Draw each vehicle's initial heading in [-pi, pi) (else keep the file's)."""
    wind_sigma_m_s: tuple[float, float] = (0.0, 3.0)
    """Horizontal turbulence intensity sigma_u = sigma_v (sigma_w is half of it), m/s."""
    wind_mean_m_s: tuple[float, float] = (0.0, 3.0)
    """Mean wind speed, m/s."""
    wind_from_deg: tuple[float, float] = (0.0, 360.0)
    """Compass direction the mean wind blows from, degrees."""
    wind_start_s: tuple[float, float] = (0.0, 0.0)
    """Mission time the wind switches on, s (0 = from the start, through the convergence)."""
    topology: Topology = Topology.FIXED
    """``fixed`` keeps the file's graph, ``random`` draws one per draw."""
    min_target_spacing_m: float = 0.35
    """Random graphs must put every final position (containment points and leaders' offsets, in
    every formation) at least this far apart, m."""
    converge_tolerance_m: float = 0.1
    """Containment error below which a follower counts as converged (``converge_time_s``), m."""
    duration_s: float = 25.0
    """Length of each run unless ``fleet sweep --duration`` says otherwise, s."""
    seed: int = 6
    """Master seed: draw k uses the generator seeded with (seed, k), whatever the run count."""


def parse_sweep_section(config: FleetConfig) -> SweepSettings:
    """``[safety.sweep]`` -> :class:`SweepSettings`; one-line ConfigError naming the key."""
    safety = config.subsystem_tables.get("safety", {})
    r = TableReader(safety, "safety").table("sweep")
    d = SweepSettings()
    region = r.vector("region_m", 4, list(d.region_m))
    if region[0] >= region[1] or region[2] >= region[3]:
        r.fail("region_m", f"expected [x_min, x_max, y_min, y_max] with min < max, got {region}")
    safety_m = config.fleet.safety_distance_m
    spacing = r.number("min_spacing_m", 2.0 * safety_m, positive=True)
    if spacing <= safety_m:
        r.fail(
            "min_spacing_m",
            f"must exceed fleet.safety_distance_m ({safety_m:g} m) or runs start in collision, "
            f"got {spacing:g}",
        )
    out = SweepSettings(
        region_m=region,  # type: ignore[arg-type]
        min_spacing_m=spacing,
        leader_start=LeaderStart(
            r.string("leader_start", d.leader_start.value, choices=[x.value for x in LeaderStart])
        ),
        leader_jitter_m=r.number("leader_jitter_m", d.leader_jitter_m, non_negative=True),
        random_yaw=r.boolean("random_yaw", d.random_yaw),
        wind_sigma_m_s=_range(r, "wind_sigma_m_s", d.wind_sigma_m_s),
        wind_mean_m_s=_range(r, "wind_mean_m_s", d.wind_mean_m_s),
        wind_from_deg=_range(r, "wind_from_deg", d.wind_from_deg, minimum=-360.0, maximum=720.0),
        wind_start_s=_range(r, "wind_start_s", d.wind_start_s),
        topology=Topology(
            r.string("topology", d.topology.value, choices=[t.value for t in Topology])
        ),
        min_target_spacing_m=r.number(
            "min_target_spacing_m", d.min_target_spacing_m, positive=True
        ),
        converge_tolerance_m=r.number(
            "converge_tolerance_m", d.converge_tolerance_m, positive=True
        ),
        duration_s=r.number("duration_s", d.duration_s, positive=True),
        seed=r.integer("seed", d.seed, minimum=0),
    )
    r.done()
    if out.wind_start_s[1] > config.mission.duration_s:
        raise ConfigError(
            f"safety.sweep.wind_start_s: {out.wind_start_s[1]:g} s is after the mission ends "
            f"({config.mission.duration_s:g} s)"
        )
    return out


def _range(
    r: TableReader,
    name: str,
    default: tuple[float, float],
    *,
    minimum: float = 0.0,
    maximum: float | None = None,
) -> tuple[float, float]:
    lo, hi = r.vector(name, 2, list(default))
    if lo > hi:
        r.fail(name, f"expected [low, high] with low <= high, got [{lo:g}, {hi:g}]")
    if lo < minimum or (maximum is not None and hi > maximum):
        top = "" if maximum is None else f" and <= {maximum:g}"
        r.fail(name, f"values must be >= {minimum:g}{top}, got [{lo:g}, {hi:g}]")
    return (lo, hi)
