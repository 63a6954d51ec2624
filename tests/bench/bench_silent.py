"""Issue 12's last goal as a Monte Carlo figure: 10 % mesh loss and one silent vehicle, 0 below γ.

Each draw is a ``fleet sweep`` draw of ``configs/paper.toml`` (random starts on the ground, wind,
its filtered arm: the paper's expanded error + the filter) with ``[sim] mesh_loss = 0.1`` and one
random vehicle's companion dead from a random time in ``SILENT_FROM_S`` (its autopilot flies the
last setpoint for COM_OF_LOSS_T, then Hold; ``sitl_bridge.fleet.silent``). Prints the runs below
the safety distance with their exact 95 % interval, the closest pass and the fallbacks; never
asserts on time. Each draw replays with ``fleet sim`` from the file the bench prints.

Run: ``QUADFLEET_SILENT_DRAWS=N [QUADFLEET_SILENT_CPU_S=S] python -m pytest
tests/bench/bench_silent.py -q -s`` (N draws, default 4; stop early once S CPU seconds are used;
``QUADFLEET_SILENT_FIRST=K`` starts at draw K).
"""

from __future__ import annotations

import os
import time
import tomllib

import numpy as np
import pytest

from companion.config import load_fleet_config
from sitl_bridge.fleet.sweep.config import parse_sweep_section
from sitl_bridge.fleet.sweep.draw import arm_table, draw_scenario
from sitl_bridge.fleet.sweep.run import run_one
from sitl_bridge.fleet.sweep.stats import clopper_pearson
from sitl_bridge.toml_write import dumps
from tests.bench.machine import describe
from tests.conftest import PAPER

DRAWS = int(os.environ.get("QUADFLEET_SILENT_DRAWS", "4"))
FIRST = int(os.environ.get("QUADFLEET_SILENT_FIRST", "0"))
"""The first draw's index (to split a long study over processes)."""
CPU_BUDGET_S = float(os.environ.get("QUADFLEET_SILENT_CPU_S", "inf"))
LOSS = 0.1
SILENT_FROM_S = (0.5, 20.0)
"""The companion dies in the take-off burst, the convergence or the hold (runs are 25 s)."""
SEED = 12


def draw_file(raw: dict, config, settings, k: int) -> tuple[str, str, float]:
    """-> (the fleet file's text, the silent vehicle, its death time) of draw ``k``."""
    rng = np.random.default_rng([SEED, k])
    vid = str(rng.choice(config.ids))
    from_s = round(float(rng.uniform(*SILENT_FROM_S)), 2)
    table = arm_table(raw, draw_scenario(config, settings, k), "filtered")
    table.setdefault("sim", {}).update(
        {"mesh_loss": LOSS, "silent_vehicle": vid, "silent_from_s": from_s}
    )
    header = f"bench_silent draw {k}: {vid} silent from {from_s} s, {LOSS:.0%} mesh loss"
    return dumps(table, header), vid, from_s


@pytest.mark.timeout(0)  # bounded by DRAWS and CPU_BUDGET_S; the 300 s default would cut a run
def test_lossy_mesh_and_a_silent_vehicle_random_draws():
    config = load_fleet_config(PAPER)
    settings = parse_sweep_section(config)
    raw = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    gamma = config.fleet.safety_distance_m
    print(f"\nmachine: {describe()}")
    results, cpu0, wall0 = [], time.process_time(), time.perf_counter()
    for k in range(FIRST, FIRST + DRAWS):
        if time.process_time() - cpu0 > CPU_BUDGET_S:
            break
        text, vid, from_s = draw_file(raw, config, settings, k)
        r = run_one(text, settings.duration_s, settings.converge_tolerance_m)
        r.update(draw=k, vehicle=vid, from_s=from_s)
        results.append(r)
        print(
            f"draw {k:4d}: {vid} silent from {from_s:5.2f} s: "
            + (
                r["error"]
                if "error" in r
                else f"min sep {r['min_separation_m']:.3f} m, "
                f"fallback samples {r['safety_fallback_samples']}, "
                f"interventions {r['safety_intervention_fraction']:.1%}"
            ),
            flush=True,
        )
    _summary(results, gamma, time.process_time() - cpu0, time.perf_counter() - wall0)


def _summary(results: list[dict], gamma: float, cpu: float, wall: float) -> None:
    ok = [r for r in results if "error" not in r]
    below = [r for r in ok if r["collisions"] > 0 or r["min_separation_m"] < gamma]
    lo, hi = clopper_pearson(len(below), len(ok))
    print(f"{len(ok)} runs ({len(results) - len(ok)} errors), {cpu:.0f} s CPU, {wall:.0f} s wall")
    print(f"runs below {gamma:g} m: {len(below)} / {len(ok)}, 95 % CI [{lo:.4f}, {hi:.4f}]")
    if ok:
        worst = min(ok, key=lambda r: r["min_separation_m"])
        clean = [r for r in ok if r["safety_fallback_samples"] == 0]
        print(
            f"closest pass {worst['min_separation_m']:.3f} m (draw {worst['draw']}, "
            f"{worst['vehicle']} silent from {worst['from_s']} s, "
            f"{worst['safety_fallback_samples']} fallback samples)"
        )
        if clean:
            best = min(r["min_separation_m"] for r in clean)
            print(f"closest pass of a run without fallback: {best:.3f} m")
        fallback = [r for r in ok if r["safety_fallback_samples"] > 0]
        mean = np.mean([r["safety_intervention_fraction"] for r in ok])
        print(
            f"runs with fallback: {len(fallback)} / {len(ok)}, fallback samples "
            f"{sum(r['safety_fallback_samples'] for r in ok)}; interventions {mean:.1%} mean"
        )
