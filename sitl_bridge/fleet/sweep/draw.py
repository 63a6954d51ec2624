"""One random scenario of a sweep, and the three fleet files (arms) that fly it.

Draw k is a pure function of (``[safety.sweep] seed``, k): a sweep of 100 runs is the first 100
draws of a sweep of 1000. Each arm's file is the original fleet file with the draw written in
(initial states, wind, graph) and the arm's switches set, so ``fleet sim`` replays it alone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from companion.config import ConfigError, FleetConfig
from companion.control.graph import InteractionGraph
from sitl_bridge.fleet.sweep.config import LeaderStart, SweepSettings, Topology

ARMS = {
    "plain": {"collision_avoidance": False, "filter": "off"},
    "expanded": {"collision_avoidance": True, "filter": "off"},
    "filtered": {"collision_avoidance": True, "filter": "cbf"},
}
"""Plain containment error, the paper's expanded error, the expanded error + the safety filter."""


@dataclass(frozen=True)
class Draw:
    """Everything random about one scenario."""

    index: int
    initial: np.ndarray
    """(N, 4) [x, y, z, yaw] per vehicle, config order (z = 0: every run starts on the ground)."""
    neighbours: dict[str, list[str]] | None
    """Followers' neighbour lists of a random graph (None: the file's graph)."""
    wind: dict
    """The ``[wind]`` table of this draw."""


def draw_scenario(config: FleetConfig, settings: SweepSettings, index: int) -> Draw:
    rng = np.random.default_rng([settings.seed, index])
    initial = _initial_states(config, settings, rng)
    neighbours = (
        _random_graph(config, settings, rng) if settings.topology is Topology.RANDOM else None
    )
    sigma = float(rng.uniform(*settings.wind_sigma_m_s))
    wind = {
        **config.subsystem_tables.get("wind", {}),
        "model": "von_karman",
        "start_s": float(rng.uniform(*settings.wind_start_s)),
        "sigma_m_s": [sigma, sigma, 0.5 * sigma],
        "mean_speed_m_s": float(rng.uniform(*settings.wind_mean_m_s)),
        "mean_from_deg": float(rng.uniform(*settings.wind_from_deg)) % 360.0,
        "seed": int(rng.integers(0, 2**31 - 1)),
    }
    return Draw(index, initial, neighbours, wind)


def arm_table(raw: dict, draw: Draw, arm: str) -> dict:
    """The fleet file (as a TOML table) of ``draw`` flown by ``arm``."""
    data = copy.deepcopy(raw)
    for k, vehicle in enumerate(data["vehicles"]):
        vehicle["initial"] = [float(x) for x in draw.initial[k]]
        if draw.neighbours is not None and vehicle["id"] in draw.neighbours:
            vehicle["neighbours"] = list(draw.neighbours[vehicle["id"]])
    data["wind"] = dict(draw.wind)
    data.setdefault("controller", {})["collision_avoidance"] = ARMS[arm]["collision_avoidance"]
    safety = {k: v for k, v in data.get("safety", {}).items() if k != "sweep"}
    safety["filter"] = ARMS[arm]["filter"]
    data["safety"] = safety
    return data


def _initial_states(config: FleetConfig, s: SweepSettings, rng: np.random.Generator) -> np.ndarray:
    n = len(config.vehicles)
    x0, x1, y0, y1 = s.region_m
    near_slot = s.leader_start is LeaderStart.CONFIGURED
    for _ in range(50):
        placed: list[np.ndarray] = []
        for v in config.vehicles:
            for _ in range(2000):
                if near_slot and v.role.value == "leader":
                    radius, angle = s.leader_jitter_m * np.sqrt(rng.uniform()), rng.uniform(0, 6.3)
                    p = np.array(v.initial[:2]) + radius * np.array([np.cos(angle), np.sin(angle)])
                else:
                    p = rng.uniform([x0, y0], [x1, y1])
                if all(np.hypot(*(p - q)) >= s.min_spacing_m for q in placed):
                    placed.append(p)
                    break
            else:
                break
        if len(placed) == n:
            break
    else:
        raise ConfigError(
            f"safety.sweep.region_m: cannot place {n} vehicles {s.min_spacing_m:g} m apart in it"
        )
    yaw = (
        rng.uniform(-np.pi, np.pi, n)
        if s.random_yaw
        else np.array([v.initial[3] for v in config.vehicles])
    )
    return np.column_stack([np.array(placed), np.zeros(n), yaw])


def _random_graph(
    config: FleetConfig, s: SweepSettings, rng: np.random.Generator
) -> dict[str, list[str]]:
    """A leader-reachable graph whose final positions keep ``min_target_spacing_m`` apart."""
    leaders = [v.id for v in config.leaders]
    followers = [v.id for v in config.followers]
    for _ in range(2000):
        heard: dict[str, list[str]] = {}
        for f in followers:
            n_lead, n_fol = int(rng.integers(0, 3)), int(rng.integers(0, 3))
            others = [x for x in followers if x != f]
            n_fol = min(n_fol, len(others))
            n_lead = max(min(n_lead, len(leaders)), 1 if n_fol == 0 else 0)
            heard[f] = [str(x) for x in rng.choice(leaders, n_lead, replace=False)] + [
                str(x) for x in rng.choice(others, n_fol, replace=False)
            ]
        try:
            graph = InteractionGraph.from_neighbours(
                config.ids, leaders, {v.id: heard.get(v.id, []) for v in config.vehicles}
            )
        except ConfigError:
            continue  # some follower hears no leader, even indirectly
        if _targets_apart(config, graph, leaders, s.min_target_spacing_m):
            return heard
    raise ConfigError(
        "safety.sweep.min_target_spacing_m: no random graph keeps the final positions "
        f'{s.min_target_spacing_m:g} m apart (lower it or use topology = "fixed")'
    )


def _targets_apart(config, graph, leaders, spacing) -> bool:
    w = graph.containment_weights
    for formation in config.mission.formations:
        offsets = np.array([formation.offsets[lid] for lid in leaders])[:, :3]
        points = np.vstack([w @ offsets, offsets])
        d = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
        if d.min() < spacing:
            return False
    return True
