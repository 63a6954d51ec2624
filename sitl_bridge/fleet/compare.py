"""``fleet compare``: SGASMC against the PID and ASMC baselines on one scenario and seed.

Also runs the two design switches the control-math note asks to show side by side: the paper's
law without the expanded error, and with neighbours' accelerations ignored.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from companion.config import ControllerKind, FleetConfig, NeighbourFeedforward
from sitl_bridge.config import SimulationConfig
from sitl_bridge.fleet import plots
from sitl_bridge.fleet.progress import ProgressBar
from sitl_bridge.fleet.rundir import _fmt, _jsonable, score
from sitl_bridge.fleet.sim import RunOptions, simulate

KEYS = (
    "iae",
    "control_effort",
    "error_rms",
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "min_separation_m",
    "collisions",
    "max_gain",
)


def _series(record) -> dict[str, np.ndarray]:
    t = record.t
    err = np.linalg.norm(record.error[..., :3].reshape(len(t), -1), axis=1)
    ctl = np.linalg.norm(record.command[..., :3].reshape(len(t), -1), axis=1)
    iae = np.concatenate([[0.0], np.cumsum(0.5 * (err[1:] + err[:-1]) * np.diff(t))])
    return {"t": t, "error": err, "control": ctl, "iae": iae}


def compare(
    config: FleetConfig, sim: SimulationConfig, out: Path, duration_s: float | None = None
) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    arms, variants = _arms(config, duration_s)
    result: dict = {}
    series = {}
    for name, (cfg, opts) in {**arms, **variants}.items():
        bar = ProgressBar(f"{name:>28}")
        run = simulate(cfg, sim, opts, progress=bar)
        bar.close()
        m = score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m)
        entry = {k: m[k] for k in KEYS}
        entry["wall_time_s"] = run.wall_time_s
        if name in arms:
            result[name] = entry
            series[name] = _series(run.record)
        else:
            result.setdefault("variants", {})[name] = entry
    result["scenario"] = {
        "config": str(config.source),
        "plant": sim.sim.plant.value,
        "wind_seed": sim.wind.seed,
        "collision_avoidance": config.controller.collision_avoidance,
        "neighbour_feedforward": config.controller.neighbour_feedforward.value,
    }
    (out / "comparison.json").write_text(json.dumps(_jsonable(result), indent=2) + "\n")
    plots.comparison(series, out / "comparison.png")
    end = duration_s or config.mission.duration_s
    wind_start = sim.wind.start_s if sim.wind.model.value != "none" else None
    if wind_start is not None and wind_start >= end:
        wind_start = None
    if wind_start is not None:
        for name, s in series.items():
            k = np.searchsorted(s["t"], wind_start)
            result[name]["iae_under_wind"] = float(s["iae"][-1] - s["iae"][k])
        (out / "comparison.json").write_text(json.dumps(_jsonable(result), indent=2) + "\n")
    (out / "report.md").write_text(_report(result, wind_start))
    return result


def _arms(
    config: FleetConfig, duration_s: float | None
) -> tuple[dict[str, tuple[FleetConfig, RunOptions]], dict[str, tuple[FleetConfig, RunOptions]]]:
    """The three laws, and the two SGASMC design variants (plain containment, the other
    neighbour feed-forward)."""
    arms: dict[str, tuple[FleetConfig, RunOptions]] = {
        "pid": (config, RunOptions(controller=ControllerKind.PID, duration_s=duration_s)),
        "asmc": (config, RunOptions(controller=ControllerKind.ASMC, duration_s=duration_s)),
        "sgasmc": (config, RunOptions(controller=ControllerKind.SGASMC, duration_s=duration_s)),
    }
    other_ff = (
        NeighbourFeedforward.IGNORE
        if config.controller.neighbour_feedforward is NeighbourFeedforward.BROADCAST
        else NeighbourFeedforward.BROADCAST
    )
    variants = {
        "sgasmc_plain_containment": (
            config,
            RunOptions(controller=ControllerKind.SGASMC, collision_avoidance=False),
        ),
        f"sgasmc_feedforward_{other_ff.value}": (
            dataclasses.replace(
                config,
                controller=dataclasses.replace(config.controller, neighbour_feedforward=other_ff),
            ),
            RunOptions(controller=ControllerKind.SGASMC),
        ),
    }
    return arms, variants


def _report(result: dict, wind_start: float | None) -> str:
    cols = [
        "iae",
        "control_effort",
        "error_rms",
        "containment_error_rms_m",
        "tracking_error_rms_m",
        "min_separation_m",
    ]
    if wind_start is not None:
        cols.insert(1, "iae_under_wind")
    lines = [
        "# Controller comparison (paper Fig. 13)",
        "",
        f"Scenario: `{result['scenario']['config']}`, plant `{result['scenario']['plant']}`, "
        f"wind seed {result['scenario']['wind_seed']}. Lower is better except separation.",
        "",
        "| controller | " + " | ".join(cols) + " |",
        "| --- | " + " | ".join("---" for _ in cols) + " |",
    ]
    for name in ("pid", "asmc", "sgasmc"):
        lines.append(
            f"| {name.upper()} | " + " | ".join(_fmt(result[name][c]) for c in cols) + " |"
        )
    lines += [
        "",
        "Design variants of SGASMC:",
        "",
        "| variant | iae | error_rms | min_separation_m | collisions |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, m in result.get("variants", {}).items():
        lines.append(
            f"| {name} | {_fmt(m['iae'])} | {_fmt(m['error_rms'])} | "
            f"{_fmt(m['min_separation_m'])} | {m['collisions']} |"
        )
    if wind_start is not None:
        lines += ["", f"`iae_under_wind` integrates from the wind's start (t = {wind_start:g} s)."]
    lines += ["", "![comparison](comparison.png)", ""]
    return "\n".join(lines)
