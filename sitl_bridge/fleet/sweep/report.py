"""``report.md`` and the plots of a sweep directory, from the summary that ``sweep.json`` holds."""

from __future__ import annotations

from pathlib import Path

from sitl_bridge.fleet import plots
from sitl_bridge.fleet.rundir import _fmt


def write_outputs(out: Path, summary: dict, safety_m: float) -> list[Path]:
    runs = summary["runs"]
    ok = [r for r in runs if "error" not in r]
    separations = {
        arm: [r["min_separation_m"] for r in ok if r["arm"] == arm] for arm in summary["arms"]
    }
    expanded = {r["draw"]: r for r in ok if r["arm"] == "expanded"}
    points = [
        (
            r["safety_intervention_fraction"],
            r["containment_error_rms_m"],
            r["iae"] - expanded[r["draw"]]["iae"],
        )
        for r in ok
        if r["arm"] == "filtered" and r["draw"] in expanded
    ]
    figures = [
        plots.sweep_separation_histograms(separations, safety_m, out / "min_separation.png"),
        plots.sweep_error_vs_intervention(points, out / "error_vs_intervention.png"),
    ]
    (out / "report.md").write_text(_report(summary, safety_m, figures))
    return figures


def _report(summary: dict, safety_m: float, figures: list[Path]) -> str:
    d, s, arms = summary["draws"], summary["sweep"], summary["arms"]
    lines = _intro(d, s, safety_m) + _arm_rows(arms) + _cost_rows(summary)
    lines += _closing(s, arms)
    for fig in figures:
        lines += [f"![{fig.stem}]({fig.name})", ""]
    return "\n".join(lines)


def _intro(d: dict, s: dict, safety_m: float) -> list[str]:
    """Title, what was drawn, and the arms table's header."""
    return [
        "# Monte Carlo sweep: separation with and without the safety filter",
        "",
        f"`{s['config']}`, {d['count']} draws x 3 arms, {d['duration_s']:g} s each, "
        f"safety distance {safety_m:g} m. Command: `{s.get('command') or 'fleet sweep'}`.",
        "",
        "Draws: start on the ground in x, y in "
        f"[{d['region_m'][0]:g}, {d['region_m'][1]:g}] x [{d['region_m'][2]:g}, "
        f"{d['region_m'][3]:g}] m, at least {d['min_spacing_m']:g} m apart, "
        f"{'random' if d['random_yaw'] else 'configured'} headings; Von Kármán wind with "
        f"sigma_u = sigma_v in [{d['wind_sigma_m_s'][0]:g}, {d['wind_sigma_m_s'][1]:g}] m/s "
        f"(sigma_w half), mean [{d['wind_mean_m_s'][0]:g}, {d['wind_mean_m_s'][1]:g}] m/s from "
        f"[{d['wind_from_deg'][0]:g}, {d['wind_from_deg'][1]:g}] deg, switched on at "
        f"[{d['wind_start_s'][0]:g}, {d['wind_start_s'][1]:g}] s, a fresh turbulence seed each; "
        f"graph {d['topology']}"
        + (
            f" (leader-reachable, final positions >= {d['min_target_spacing_m']:g} m apart)."
            if d["topology"] == "random"
            else "."
        ),
        "",
        "| arm | runs | runs below | rate | 95 % CI (Clopper-Pearson) | min sep. min / p01 / p50 "
        "[m] | containment RMS mean / p95 [m] | tracking RMS mean [m] | IAE mean [m s] | "
        "converge median [s] (never) | interventions mean | fallback runs |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]


def _arm_rows(arms: dict) -> list[str]:
    lines = []
    for name, a in arms.items():
        sep, ce, te, iae, ct = (
            a["min_separation_m"],
            a["containment_error_rms_m"],
            a["tracking_error_rms_m"],
            a["iae"],
            a["converge_time_s"],
        )
        lo, hi = a["collision_rate_ci95"]
        lines.append(
            f"| {name} | {a['runs']} | {a['collisions']} | {_fmt(a['collision_rate'])} | "
            f"[{lo:.4f}, {hi:.4f}] | {_fmt(sep['min'])} / {_fmt(sep['p01'])} / "
            f"{_fmt(sep['p50'])} | {_fmt(ce['mean'])} / {_fmt(ce['p95'])} | "
            f"{_fmt(te['mean'])} | {_fmt(iae['mean'])} | {_fmt(ct['p50'])} ({ct['never']}) | "
            f"{_pct(a['safety_intervention_fraction']['mean'])} | {a['safety_fallback_runs']} |"
        )
    return lines


def _cost_rows(summary: dict) -> list[str]:
    lines: list[str] = []
    cost = summary["filter_cost_vs_expanded"]
    lines += [
        "",
        f"What the filter costs, paired on the same {cost['draws']} draws (filtered minus "
        "expanded; mean / median / p95):",
        "",
        "| quantity | mean | median | p95 | mean relative |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key in ("iae", "containment_error_rms_m", "tracking_error_rms_m"):
        c = cost[key]
        lines.append(
            f"| {key} | {_fmt(c['mean'])} | {_fmt(c['p50'])} | {_fmt(c['p95'])} | "
            f"{_pct(c['relative_mean'])} |"
        )
    return lines


def _closing(s: dict, arms: dict) -> list[str]:
    lines: list[str] = []
    errors = sum(a["errors"] for a in arms.values())
    lines += [
        "",
        f"Runs that failed: {errors}. A run collides when any airborne pair comes below the "
        "safety distance (`sitl_bridge/fleet/metrics.py`). Every run's fleet file is under "
        "`runs/`; replay one with the command in its header.",
        "",
        f"Flown on {s.get('scheduler')} Dask ({s.get('workers') or '?'} workers) in "
        f"{_fmt(s.get('wall_time_s'))} s: {_fmt(s.get('runs_per_minute'))} runs/min on "
        f"{s.get('machine')}.",
        "",
    ]
    return lines


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f} %"
