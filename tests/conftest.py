"""Shared fixtures: the repository's configs and a builder for small fleet files."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "configs" / "paper.toml"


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
