"""The bridge's wind keeps mission time (sitl_bridge/bridge/mission_clock.py).

``[wind] start_s`` is mission time, as in ``fleet sim``; the bridge counts it from the mission
time 0 the fleet file gives, or that ``fleet sitl`` tells it on stdin once the companions have
agreed it. Before the fix the paper's gusts started at bridge time 45 s: 5 s early in lockstep,
9-10 s early in real time.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from companion.config.loader import parse_fleet_config
from sitl_bridge.bridge.core import Bridge
from sitl_bridge.bridge.mission_clock import (
    STDIN,
    default_mission_zero,
    format_line,
    parse_line,
    parse_mission_zero,
)
from sitl_bridge.config import ClockMode, load_simulation_config


def _config(start: dict):
    return parse_fleet_config(
        {
            "fleet": {"name": "w", "safety_distance_m": 0.2},
            "controller": {"rate_hz": 50.0},
            "mission": {
                "duration_s": 30.0,
                "segments": [{"kind": "hold", "start_s": 0.0}],
                "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
            },
            "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 0.0, 0.0, 0.0]}],
            "wind": {"model": "von_karman", "start_s": 0.5, "mean_speed_m_s": 2.0},
            "link": start,
        }
    )


def _bridge(config) -> Bridge:
    return Bridge(config, load_simulation_config(config), config.vehicles, ClockMode.LOCKSTEP)


def _first_wind_s(bridge: Bridge, until_s: float) -> float | None:
    """Bridge time of the first step that sampled a wind (the ramp is 0 at its very start)."""
    while bridge.now < until_s:
        bridge.step(emit=False)
        if np.any(bridge.wind != 0.0):
            return bridge.now - bridge.dt
    return None


def _starts_at(first: float | None, bridge_s: float, bridge: Bridge) -> bool:
    return first is not None and bridge_s - 1e-9 <= first <= bridge_s + bridge.dt + 1e-9


def test_the_fleet_files_start_time_is_mission_time_0_for_the_wind() -> None:
    config = _config({"start": "autopilot_clock", "start_at_s": 2.0})
    assert default_mission_zero(config) == 2.0
    bridge = _bridge(config)
    assert _starts_at(_first_wind_s(bridge, 4.0), 2.5, bridge)  # mission 0.5 s, not bridge 0.5


def test_an_agreed_start_is_calm_until_told_then_counts_from_it() -> None:
    config = _config({"start": "fleet"})
    assert default_mission_zero(config) == 0.0  # a bridge run by hand: bridge time
    bridge = _bridge(config)
    bridge.wait_for_mission_zero()
    assert _first_wind_s(bridge, 1.5) is None  # nobody said: calm, not bridge time 0.5
    assert bridge.set_mission_zero(3.25)
    assert not bridge.set_mission_zero(1.0)  # once only: the wind's clock does not jump
    assert bridge.mission_zero_s == 3.25
    assert _starts_at(_first_wind_s(bridge, 5.0), 3.75, bridge)


def test_a_start_told_after_the_wind_was_due_says_so() -> None:
    bridge = _bridge(_config({"start": "fleet"}))
    bridge.wait_for_mission_zero()
    while bridge.now < 2.0:
        bridge.step(emit=False)
    assert not bridge.set_mission_zero(bridge.now - 1.0)  # wind due 0.5 s ago
    bridge.step(emit=False)
    assert np.any(bridge.wind != 0.0)  # it starts now, at once


def test_control_lines_and_the_option_refuse_junk() -> None:
    assert parse_line(format_line(5.05)) == 5.05
    for junk in ("", "mission-zero", "mission-zero nan", "mission-zero -1", "zero 3", "x" * 50):
        with pytest.raises(ValueError):
            parse_line(junk)
    assert parse_mission_zero("stdin") == STDIN and parse_mission_zero("4.5") == 4.5
    out = subprocess.run(
        [sys.executable, "-m", "sitl_bridge.cli", "--config", "configs/paper.toml",
         "--mission-zero", "inf"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "sitl-bridge: --mission-zero: want seconds >= 0 or 'stdin', got 'inf'"
    ]
