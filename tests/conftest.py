"""Shared fixtures: the repository's configs and a builder for small fleet files."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "configs" / "paper.toml"


def pytest_sessionstart(session) -> None:
    """Compile the companion's numba kernels (a leader's and a follower's law, the filter) into
    their on-disk cache before any test starts a fleet. On a clean clone every companion process
    of the first fleet would otherwise compile them at once: 16 s of CPU each on the 2-core box,
    more than a lockstep bridge waits for its first answers. About 1 s once cached."""
    from companion.config import build_graph, build_mission, load_fleet_config
    from companion.control.formation_containment import FormationContainmentController
    from companion.control.step import ControlStep
    from companion.wiring import safety_filter

    config = load_fleet_config(PAPER)
    for role in ("leader", "follower"):
        index = next(v.index for v in config.vehicles if v.role.value == role)
        law = FormationContainmentController(
            build_graph(config), build_mission(config), config.controller, agents=[index]
        )
        step = ControlStep(law, safety_filter(config), check=True)
        step.warm_up(len(config.vehicles), 1.0 / config.controller.rate_hz)


def run_fleet(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    """``fleet ARGS...`` as a real process from the repository root, output captured."""
    return subprocess.run(
        [sys.executable, "-m", "sitl_bridge.fleet.cli", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def minimal_fleet() -> dict:
    """Two leaders and one follower between them: the smallest containment problem."""
    return copy.deepcopy(
        {
            "fleet": {"name": "mini", "safety_distance_m": 0.3},
            "controller": {"kind": "sgasmc", "rate_hz": 100.0},
            "mission": {
                "duration_s": 20.0,
                "segments": [
                    {"kind": "takeoff", "start_s": 0.0, "altitude_m": 1.0, "duration_s": 3.0}
                ],
                "formations": [
                    {
                        "name": "line",
                        "start_s": 0.0,
                        "offsets": {"L1": [1.0, 0.0, 0.0], "L2": [-1.0, 0.0, 0.0]},
                    }
                ],
            },
            "vehicles": [
                {"id": "L1", "role": "leader", "initial": [1.0, 0.0, 0.0, 0.0]},
                {"id": "L2", "role": "leader", "initial": [-1.0, 0.0, 0.0, 0.0]},
                {
                    "id": "F1",
                    "role": "follower",
                    "neighbours": ["L1", "L2"],
                    "initial": [0.0, -1.0, 0.0, 0.0],
                },
            ],
        }
    )


@pytest.fixture
def mini() -> dict:
    return minimal_fleet()
