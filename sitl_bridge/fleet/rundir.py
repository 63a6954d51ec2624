"""Writes a run directory: ``states.csv``, ``metrics.json``, ``report.md`` and the plots.

The same writer serves ``fleet sim`` and ``fleet sitl`` so their directories can be compared
file by file. The figures are drawn by worker processes (:mod:`sitl_bridge.fleet.figures`) while
``states.csv`` and ``metrics.json`` are written: a plot never delays what is recorded.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from companion.config import FleetConfig
from sitl_bridge.fleet.figures import FigureWorkers, run_figures
from sitl_bridge.fleet.metrics import compute_metrics
from sitl_bridge.fleet.record import FlightRecord


def score(record: FlightRecord, config: FleetConfig, settle_s: float, airborne_m: float) -> dict:
    return compute_metrics(
        record,
        safety_distance_m=config.fleet.safety_distance_m,
        settle_s=settle_s,
        airborne_m=airborne_m,
    )


def write_run(
    out: Path,
    config: FleetConfig,
    record: FlightRecord,
    metrics: dict,
    *,
    title: str,
    details: dict,
    figures: FigureWorkers | None = None,
) -> dict:
    """Write everything; returns the JSON-able metrics as written.

    ``figures``: workers already started (``fleet sim`` starts them before its loop); without
    them the call starts its own.
    """
    if figures is None:
        with FigureWorkers() as workers:
            return write_run(
                out, config, record, metrics, title=title, details=details, figures=workers
            )
    out.mkdir(parents=True, exist_ok=True)
    series = metrics.pop("min_separation_series", None)
    metrics = {**metrics, **details}
    jobs = run_figures(
        record, config.fleet.safety_distance_m, metrics.get("safety_filter") == "cbf", series
    )
    drawing = figures.submit_rest(out, record, jobs)
    record.write_csv(out / "states.csv")
    (out / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2) + "\n")
    for future in drawing:
        future.result()
    paths = [out / name for name, _, _ in jobs]
    (out / "report.md").write_text(_report(config, metrics, paths, title))
    return metrics


def _report(config: FleetConfig, metrics: dict, figures: list[Path], title: str) -> str:
    safety = config.fleet.safety_distance_m
    ok = metrics["collisions"] == 0
    lines = [
        f"# {title}",
        "",
        f"Fleet `{config.fleet.name}` from `{config.source}`: {len(config.leaders)} leaders, "
        f"{len(config.followers)} followers, controller `{metrics.get('controller')}`, "
        f"collision avoidance {'on' if metrics.get('collision_avoidance') else 'off'}, "
        f"plant `{metrics.get('plant')}`.",
        "",
        f"**Separation:** minimum {_fmt(metrics['min_separation_m'])} m "
        f"({' and '.join(metrics['min_separation_pair'] or [])} at t = "
        f"{_fmt(metrics['min_separation_t_s'])} s) against a safety distance of {safety:g} m: "
        + ("no pair came closer." if ok else f"**{metrics['collisions']} pair-events below it.**"),
        "",
        _safety_line(metrics),
        "",
        "| metric | value |",
        "| --- | --- |",
    ]
    for key, value in metrics.items():
        if isinstance(value, float | int | str | bool) or value is None:
            lines.append(f"| `{key}` | {_fmt(value)} |")
    lines += ["", "Definitions are in `sitl_bridge/fleet/metrics.py`.", ""]
    for fig in figures:
        lines += [f"![{fig.stem}]({fig.name})", ""]
    lines += [
        f"Machine: {platform.node()} ({platform.machine()}, Python {platform.python_version()})",
        "",
    ]
    return "\n".join(lines)


def _safety_line(metrics: dict) -> str:
    if metrics.get("safety_filter") != "cbf":
        return "**Safety filter:** off (commands flown as the law computed them)."
    fallback = metrics.get("safety_fallback_samples", 0)
    return (
        f"**Safety filter:** cbf, changed "
        f"{100 * metrics.get('safety_intervention_fraction', 0.0):.2f} % of vehicle-samples, "
        f"mean correction {_fmt(metrics.get('safety_correction_mean_m_s2'))} m/s² "
        f"(max {_fmt(metrics.get('safety_correction_max_m_s2'))}), "
        + ("never infeasible." if not fallback else f"**fallback sent on {fallback} samples.**")
    )


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "–" if v is None else str(v)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
