"""Safety filter and sweep speed. Prints figures with the machine, never asserts on time.

Run: ``.venv/bin/python -m pytest tests/bench/bench_safety.py -q -s``.
Goal (issue 6): <= 200 us per vehicle per step with 8 nearby vehicles.
"""

from __future__ import annotations

import os
import time

import numpy as np

from companion.config import load_fleet_config
from companion.control.formation_containment import FleetState
from companion.control.safety import SafetyFilter
from companion.safety_settings import parse_safety_section
from sitl_bridge.fleet.sweep.study import run_sweep
from sitl_bridge.vehicle.plant import warm_up
from tests.bench.goals import report
from tests.bench.machine import describe
from tests.conftest import PAPER


def _neighbourhood(nearby: int, blocked: bool, seed: int = 0) -> tuple[FleetState, np.ndarray]:
    """Vehicle 0 among ``nearby`` others (all within the filter's radius); ``blocked``: vehicle 0
    heads into the nearest one, so the QP runs every step, else nothing constrains it."""
    rng = np.random.default_rng(seed)
    spacing = 0.5 if blocked else 1.2
    half = max(2.0, 0.9 * spacing * np.sqrt(nearby + 1))  # room enough, inside radius_m = 6
    points = [np.zeros(2)]
    while len(points) < nearby + 1:
        p = rng.uniform(-half, half, 2)
        if min(np.hypot(*(p - q)) for q in points) > spacing:
            points.append(p)
    state = FleetState.zeros(nearby + 1)
    state.position[:, :2] = points
    state.position[:, 2] = 1.5
    state.velocity[1:, :2] = rng.uniform(-0.3, 0.3, (nearby, 2)) if blocked else 0.0
    offsets = state.position[1:] - state.position[0]
    nearest = 1 + int(np.argmin(np.linalg.norm(offsets, axis=1)))
    toward = offsets[nearest - 1] / np.linalg.norm(offsets[nearest - 1])
    nominal = (4.0 * toward if blocked else -0.5 * toward)[None, :]
    if blocked:
        state.velocity[0] = 1.0 * toward
    return state, nominal


def _time_per_call(f: SafetyFilter, own, state, nominal, calls: int = 1500) -> tuple[float, dict]:
    ages = np.zeros(len(state.yaw))
    best, info = np.inf, None
    for _ in range(3):
        f.reset()
        start = time.perf_counter()
        for k in range(calls):
            _, info = f.filter(0.01 * k, own, state, ages, nominal)
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e6, info


def test_filter_time_per_vehicle_per_step():
    cfg = load_fleet_config(PAPER)
    settings = parse_safety_section(cfg)
    print(f"\nmachine: {describe()}")
    for nearby in (1, 8, 32):
        for blocked in (False, True):
            state, nominal = _neighbourhood(nearby, blocked)
            f = SafetyFilter(settings, cfg.controller.limits, cfg.fleet.safety_distance_m)
            us, info = _time_per_call(f, [0], state, nominal)
            what = "QP every step" if info.intervened[0] else "nominal passes"
            print(
                f"safety filter, one vehicle (companion), {nearby:2d} nearby, {what:>14}: "
                f"{us:7.1f} us per step"
            )
    state = FleetState.zeros(8)
    rng = np.random.default_rng(1)
    state.position[:] = rng.uniform(-1.0, 1.0, (8, 3)) + np.array([0.0, 0.0, 1.5])
    state.velocity[:] = rng.uniform(-1.0, 1.0, (8, 3))
    nominal = rng.uniform(-2.5, 2.5, (8, 3))
    f = SafetyFilter(settings, cfg.controller.limits, cfg.fleet.safety_distance_m)
    us, info = _time_per_call(f, np.arange(8), state, nominal)
    print(
        f"safety filter, whole 8-vehicle fleet in one call ({int(info.intervened.sum())} QPs): "
        f"{us:7.1f} us per step ({us / 8:.1f} us per vehicle)"
    )


def test_sweep_throughput_with_one_and_two_workers(tmp_path):
    warm_up()
    print(f"\nmachine: {describe()}")
    for workers in (1, 2):
        result = run_sweep(PAPER, 4, tmp_path / f"w{workers}", workers=workers)
        s = result["sweep"]
        runs = sum(a["runs"] for a in result["arms"].values())
        print(
            f"fleet sweep, {runs} runs of {result['draws']['duration_s']:g} s (paper fleet, 3 "
            f"arms), {workers} worker(s): {s['runs_per_minute']:5.1f} runs/min "
            f"({s['wall_time_s']:.1f} s including cluster start-up)"
            + ("; baseline 107 (issue 11), goal >= 400 with 2 workers" if workers == 2 else "")
        )
        if workers == 2:
            loops = [r["wall_time_s"] for r in result["runs"] if "wall_time_s" in r]
            note = f"{s['wall_time_s']:.1f} s incl. start-up; the runs' loops {sum(loops):.1f} s"
            report("sweep", f"{s['runs_per_minute']:.0f}", note=f"{note}, load {_load()}")


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"
