"""The fixed scenarios every trial of every law flies: the same for a fair contest.

The fleet file's own mission (for ``configs/paper.toml``, the paper's, with its wind from 45 s)
and the first ``draws`` draws of ``fleet sweep`` (random starts, random Von Kármán wind from
t = 0; draw k is a pure function of ``[safety.sweep] seed`` and k, so every law and every rerun
meets the same ones). The filter switch is the sweep's: with the filter the draws fly the
``filtered`` arm, without it the ``expanded`` arm (the paper's method alone).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from companion.config import FleetConfig, load_fleet_config
from companion.control.safety import FilterKind
from companion.safety_settings import parse_safety_section
from sitl_bridge.fleet.sweep.config import parse_sweep_section
from sitl_bridge.fleet.sweep.draw import arm_table, draw_scenario
from sitl_bridge.fleet.tune.space import merged
from sitl_bridge.toml_write import dumps


@dataclass(frozen=True)
class Scenario:
    """One run every trial makes."""

    name: str
    """``mission`` or ``draw-K``."""
    table: dict
    """The fleet file flown, as TOML tables, before a trial's ``[controller]`` is written over."""
    duration_s: float
    """How long it is flown, s."""


@dataclass(frozen=True)
class Plan:
    """The scenarios of a study and what they share."""

    config: FleetConfig
    """The fleet file tuned."""
    raw: dict
    """Its TOML tables as written (the fragment is merged into these)."""
    scenarios: tuple[Scenario, ...]
    """Flown by every trial, in this order."""
    safety_filter: FilterKind
    """Whether the filter runs in every scenario."""
    converge_tolerance_m: float
    """``[safety.sweep] converge_tolerance_m`` (reported per run, as the sweep does)."""

    def texts(self, patch: Mapping) -> list[str]:
        """The fleet file of each scenario with ``patch`` (a trial's fragment) written in."""
        return [dumps(merged(s.table, patch), f"fleet tune: {s.name}") for s in self.scenarios]


def plan(
    config_path: Path,
    draws: int,
    *,
    safety: str | None = None,
    mission_duration_s: float | None = None,
    draw_duration_s: float | None = None,
) -> Plan:
    """Read the fleet file and build its scenarios; ConfigError (one line) on a bad file."""
    config = load_fleet_config(config_path)
    raw = tomllib.loads(Path(config_path).read_text(encoding="utf-8"))
    settings = parse_sweep_section(config)
    kind = FilterKind(safety) if safety else parse_safety_section(config).filter
    mission = merged(raw, {"safety": {"filter": kind.value}})
    scenarios = [
        Scenario("mission", mission, float(mission_duration_s or config.mission.duration_s))
    ]
    arm = "expanded" if kind is FilterKind.OFF else "filtered"
    length = float(draw_duration_s or settings.duration_s)
    for k in range(draws):
        table = arm_table(raw, draw_scenario(config, settings, k), arm)
        table["safety"]["filter"] = kind.value
        scenarios.append(Scenario(f"draw-{k}", table, length))
    return Plan(config, raw, tuple(scenarios), kind, settings.converge_tolerance_m)
