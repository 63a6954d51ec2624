"""What ``fleet tune`` writes into ``--out``.

- ``history.json`` / ``history.csv``: every trial (parameters, mean IAE and control effort,
  constraint values, feasibility, each scenario's scores), rewritten after every trial so an
  interrupted study keeps what it measured;
- ``best.fragment.toml``: the best feasible trial's ``[controller]`` table, to merge into the fleet
  file; ``best.toml``: the tuned fleet file with it merged in (``fleet sim best.toml`` flies it);
- ``pareto.png``: IAE against control effort of every trial, the feasible front marked;
- ``summary.json`` and ``report.md``.
"""

from __future__ import annotations

import csv
import json
import os
import platform
from pathlib import Path

from companion.config import ControllerKind
from sitl_bridge.fleet.rundir import _jsonable
from sitl_bridge.fleet.tune import space
from sitl_bridge.fleet.tune.objective import CONSTRAINTS, best, pareto
from sitl_bridge.toml_write import dumps


def study_meta(plan, opts, workers: int) -> dict:
    return {
        "config": str(plan.config.source),
        "law": opts.law.value,
        "trials": opts.trials,
        "seed": opts.seed,
        "safety_filter": plan.safety_filter.value,
        "safety_distance_m": opts.limits.safety_distance_m,
        "max_saturation": opts.limits.max_saturation,
        "scenarios": [{"name": s.name, "duration_s": s.duration_s} for s in plan.scenarios],
        "space": [vars(p) for p in space.SPACES[opts.law]],
        "scheduler": opts.scheduler or "local",
        "workers": workers,
        "command": opts.command,
        "machine": f"{platform.node()} ({platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()})",
    }


def write_history(out: Path, history: list[dict], meta: dict) -> None:
    data = {"study": meta, "trials": history}
    _atomic(out / "history.json", json.dumps(_jsonable(data), indent=1) + "\n")
    keys = [p["key"] for p in meta["space"]]
    names = [s["name"] for s in meta["scenarios"]]
    header = ["number", "state", "feasible", "iae", "control_effort", "min_separation_m"]
    header += ["saturated_fraction", *CONSTRAINTS, *keys, *(f"iae_{n}" for n in names), "error"]
    tmp = out / "history.csv.tmp"
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for h in history:
            cons = h.get("constraints") or [None, None]
            per = h.get("scenarios", {})
            w.writerow(
                [h["number"], h["state"], h.get("feasible", False), h.get("iae")]
                + [h.get("control_effort"), h.get("min_separation_m"), h.get("saturated_fraction")]
                + cons
                + [h["params"][k] for k in keys]
                + [per.get(n, {}).get("iae") for n in names]
                + [h.get("error", "")]
            )
    tmp.replace(out / "history.csv")


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def write_outputs(out: Path, plan, law: ControllerKind, history: list[dict], meta: dict) -> dict:
    top = best(history)
    summary = {
        "study": meta,
        "completed": sum(1 for h in history if h["state"] == "COMPLETE"),
        "failed": sum(1 for h in history if h["state"] == "FAIL"),
        "feasible": sum(1 for h in history if h.get("feasible")),
        "baseline": history_of(history, 0),
        "best": top,
        "pareto": [h["number"] for h in pareto(history)],
    }
    if top is not None:
        patch = space.fragment(law, top["params"])
        note = (
            f"fleet tune {meta['config']} --law {law.value}: trial {top['number']}, "
            f"mean IAE {top['iae']:.4f} over {len(meta['scenarios'])} scenarios "
            f"(filter {meta['safety_filter']})"
        )
        (out / "best.fragment.toml").write_text(dumps(patch, note + "\nmerge into the fleet file"))
        (out / "best.toml").write_text(
            dumps(space.merged(plan.raw, patch), note + "\nthe fleet file with it merged in")
        )
    _pareto_plot(history, out / "pareto.png", meta)
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1) + "\n")
    (out / "report.md").write_text(_report(summary))
    return summary


def history_of(history: list[dict], number: int) -> dict | None:
    return next((h for h in history if h["number"] == number), None)


def _pareto_plot(history: list[dict], path: Path, meta: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [h for h in history if h["state"] == "COMPLETE"]
    fig, ax = plt.subplots(figsize=(7, 5))
    for feasible, colour, label in ((True, "#1f4e9c", "feasible"), (False, "#c0392b", "not")):
        pts = [h for h in done if bool(h["feasible"]) is feasible]
        ax.scatter(
            [h["control_effort"] for h in pts], [h["iae"] for h in pts], s=18, c=colour,
            alpha=0.7, label=f"{label} ({len(pts)})",
        )  # fmt: skip
    front = pareto(history)
    if front:
        ax.plot([h["control_effort"] for h in front], [h["iae"] for h in front], "k-", lw=1)
        ax.plot([], [], "k-", label="feasible Pareto front")
    first = history_of(history, 0)
    if first and first["state"] == "COMPLETE":
        ax.scatter([first["control_effort"]], [first["iae"]], marker="*", s=150, c="#e67e22",
                   label="fleet file's gains", zorder=3)  # fmt: skip
    top = best(history)
    if top:
        ax.scatter([top["control_effort"]], [top["iae"]], s=160, facecolors="none",
                   edgecolors="k", label=f"best feasible (#{top['number']})", zorder=4)  # fmt: skip
    values = [h["iae"] for h in done]
    if values and max(values) > 10.0 * min(values) > 0:
        ax.set_yscale("log")
    ax.set_xlabel("mean control effort per scenario [m/s]")
    ax.set_ylabel("mean IAE per scenario [m s]")
    ax.set_title(f"{meta['law'].upper()}, filter {meta['safety_filter']}: {len(done)} trials")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _report(summary: dict) -> str:
    m, top, base = summary["study"], summary["best"], summary["baseline"]
    scen = ", ".join(f"{s['name']} ({s['duration_s']:g} s)" for s in m["scenarios"])
    lines = [
        f"# fleet tune: {m['law'].upper()} on `{m['config']}`, filter {m['safety_filter']}",
        "",
        f"Command: `{m['command'] or 'fleet tune'}`. {m['trials']} trials on {m['workers']} "
        f"workers ({m['scheduler']}), TPE seed {m['seed']}. Scenarios: {scen}.",
        f"Constraints: min separation >= {m['safety_distance_m']:g} m in every scenario; "
        f"saturated share <= {m['max_saturation']:g} in every scenario.",
        f"Trials: {summary['completed']} completed, {summary['failed']} failed, "
        f"{summary['feasible']} feasible.",
        "",
        "| trial | mean IAE | control effort | min sep. [m] | saturated | params |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for label, h in (("fleet file's gains", base), ("best feasible", top)):
        if h is None or h["state"] != "COMPLETE":
            lines.append(f"| {label} | (none) | | | | |")
            continue
        params = ", ".join(f"{k} = {v:.4g}" for k, v in h["params"].items())
        lines.append(
            f"| {label} (#{h['number']}) | {h['iae']:.4f} | {h['control_effort']:.1f} | "
            f"{h['min_separation_m']:.3f} | {h['saturated_fraction']:.3f} | {params} |"
        )
    lines += ["", "![Pareto](pareto.png)", ""]
    return "\n".join(lines)
