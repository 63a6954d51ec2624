"""Issue 11's goals, and what this benchmark run measured for each.

A benchmark calls :func:`report` with its figure; ``tests/bench/conftest.py`` prints every goal
at the end of the run (``make bench``) beside what was measured, the baseline measured in the
same run where the benchmark has one (else issue 11's), and "not run" for goals whose benchmark
did not run. Prints, never asserts.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Goal:
    """One row of issue 11's table."""

    figure: str
    """What is measured."""
    issue: str
    """The figure issue 11 measured (the baseline when the run has none of its own)."""
    goal: str
    """The target."""
    bench: str
    """The benchmark that measures it."""


GOALS = {
    "sim_loop_cbf": Goal(
        "fleet sim paper, filter on, loop real-time factor", "11.6x", ">= 50x", "bench_speed"
    ),
    "sim_loop_off": Goal(
        "fleet sim paper, filter off, loop real-time factor", "31x", ">= 100x", "bench_speed"
    ),
    "sim_command": Goal(
        "fleet sim paper, whole command incl. plots (wall)", "17.6 s", "<= 5 s", "bench_speed"
    ),
    "filter_step": Goal(
        "safety filter, 1 vehicle + 7 neighbours, per step", "~240 us", "<= 40 us", "bench_speed"
    ),
    "companion_tick": Goal(
        "companion CPU per control tick (mean over the mission)",
        "~1.1 ms",
        "<= 0.25 ms (p50)",
        "bench_companion",
    ),
    "companion_cpu": Goal(
        "companion CPU at 100 Hz, 8-vehicle fleet (% of a core)",
        "11-12 %",
        "<= 3 %",
        "bench_companion",
    ),
    "sitl_paper": Goal(
        "fleet sitl --lockstep paper fleet, real-time factor",
        "0.59x",
        ">= 2x",
        "bench_fleet_sitl",
    ),
    "sitl_16": Goal(
        "fleet sitl --lockstep 16 generated vehicles, real-time factor",
        "0.35x",
        ">= 1x",
        "bench_fleet_sitl",
    ),
    "sweep": Goal(
        "fleet sweep runs per minute, 2 workers, paper fleet, 25 s",
        "107",
        ">= 400",
        "bench_safety",
    ),
}
"""Issue 11's table, in its order."""

MEASURED: dict[str, tuple[str, str]] = {}
"""key -> (measured, baseline) of this run."""


def report(key: str, measured: str, baseline: str | None = None, note: str = "") -> None:
    """Print one goal's line now and keep it for the end-of-run table."""
    goal = GOALS[key]
    base = baseline if baseline is not None else f"{goal.issue} (issue 11)"
    MEASURED[key] = (measured + (f" [{note}]" if note else ""), base)
    print(f"issue 11: {goal.figure}: {measured}   baseline {base}   goal {goal.goal}")


def table() -> list[str]:
    """Every goal: figure | measured | baseline | goal."""
    rows = [("figure", "measured", "baseline", "goal")]
    for key, goal in GOALS.items():
        measured, base = MEASURED.get(key, (f"not run ({goal.bench})", f"{goal.issue} (issue 11)"))
        rows.append((goal.figure, measured, base, goal.goal))
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    return [
        " | ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows
    ]
