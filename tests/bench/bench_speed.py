"""Issue 11's figures, each printed beside its goal and beside this run's baseline.

Run: ``make bench`` or ``.venv/bin/python -m pytest tests/bench/bench_speed.py -q -s``.
The baseline is the numpy control law and safety filter as they were before the compiled
kernels (kept in tests/reference/, the oracle of tests/unit/test_control_kernels.py), timed in
the same process on the same inputs: the ratio holds on a loaded box, the absolute figures do
not. Times are CPU time of this process (``time.process_time``), best of three; prints, never
asserts. The whole-command and sweep figures have no in-process baseline: their baseline is the
one issue 11 measured (17.6 s, 107 runs/min).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from companion.config import build_graph, build_mission, load_fleet_config
from companion.control.formation_containment import FleetState, FormationContainmentController
from companion.control.safety import SafetyFilter
from companion.safety_settings import parse_safety_section
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet import sim as sim_module
from sitl_bridge.fleet.sim import RunOptions, simulate, with_safety_filter
from sitl_bridge.vehicle.plant import warm_up
from tests.bench.bench_safety import _neighbourhood
from tests.bench.goals import report
from tests.bench.machine import describe
from tests.conftest import PAPER
from tests.reference.filter_numpy import SafetyFilter as NumpyFilter
from tests.reference.formation_containment_numpy import (
    FormationContainmentController as NumpyController,
)

REPO = Path(__file__).resolve().parents[2]


def _line(figure: str, value: str, baseline: str, goal: str) -> None:
    print(f"{figure:<58} {value:>14}   baseline {baseline:>14}   goal {goal}")


def _cpu_per_call(call, calls: int) -> float:
    best = np.inf
    for _ in range(3):
        start = time.process_time()
        for k in range(calls):
            call(k)
        best = min(best, (time.process_time() - start) / calls)
    return best * 1e6


def _filter_us(cls, nearby: int, blocked: bool) -> float:
    cfg = load_fleet_config(PAPER)
    f = cls(parse_safety_section(cfg), cfg.controller.limits, cfg.fleet.safety_distance_m)
    state, nominal = _neighbourhood(nearby, blocked)
    ages = np.zeros(len(state.yaw))
    f.filter(0.0, [0], state, ages, nominal)
    return _cpu_per_call(lambda k: f.filter(0.01 * (k + 1), [0], state, ages, nominal), 1500)


def test_safety_filter_one_vehicle_seven_neighbours():
    print(f"\nmachine: {describe()}; load {os.getloadavg()[0]:.1f}")
    for blocked in (False, True):
        new, old = _filter_us(SafetyFilter, 7, blocked), _filter_us(NumpyFilter, 7, blocked)
        what = "a QP every step" if blocked else "nothing to correct"
        _line(
            f"safety filter, 1 vehicle + 7 neighbours, {what}",
            f"{new:.1f} us",
            f"{old:.1f} us ({old / new:.1f}x)",
            "<= 40 us",
        )
        if not blocked:
            report(
                "filter_step", f"{new:.1f} us", f"{old:.1f} us numpy, same run ({old / new:.1f}x)"
            )


def _controller_us(cls, agents) -> float:
    cfg = load_fleet_config(PAPER)
    ctl = cls(build_graph(cfg), build_mission(cfg), cfg.controller, agents=agents)
    n = len(cfg.vehicles)
    state = FleetState.zeros(n)
    state.position[:] = [v.initial[:3] for v in cfg.vehicles]
    state.position += np.random.default_rng(0).normal(0, 0.1, (n, 3))
    ctl.step(0.0, state, 0.01)
    return _cpu_per_call(lambda k: ctl.step(0.01 * k, state, 0.01), 2000)


def test_control_law_step():
    print(f"\nmachine: {describe()}; load {os.getloadavg()[0]:.1f}")
    for name, agents in (("one follower (a companion)", [0]), ("whole 8-vehicle fleet", None)):
        new, old = (
            _controller_us(FormationContainmentController, agents),
            _controller_us(NumpyController, agents),
        )
        _line(f"control law step, {name}", f"{new:.1f} us", f"{old:.1f} us ({old / new:.1f}x)", "")


@contextmanager
def _numpy_forms():
    """``fleet sim`` with the baseline law and filter swapped in."""
    saved = sim_module.FormationContainmentController, sim_module.SafetyFilter
    sim_module.FormationContainmentController, sim_module.SafetyFilter = (
        NumpyController,
        NumpyFilter,
    )
    try:
        yield
    finally:
        sim_module.FormationContainmentController, sim_module.SafetyFilter = saved


def _loop_rtf(config, duration: float) -> float:
    sim = load_simulation_config(config)
    simulate(config, sim, RunOptions(duration_s=1.0))
    start = time.process_time()
    run = simulate(config, sim, RunOptions(duration_s=duration))
    return run.sim_time_s / (time.process_time() - start)


def test_fleet_sim_loop_real_time_factor():
    warm_up()
    print(f"\nmachine: {describe()}; load {os.getloadavg()[0]:.1f}")
    duration = float(os.environ.get("BENCH_SIM_S", "100"))
    paper = load_fleet_config(PAPER)
    for kind, goal in (("cbf", ">= 50x"), ("off", ">= 100x")):
        cfg = with_safety_filter(paper, kind)
        new = _loop_rtf(cfg, duration)
        with _numpy_forms():
            old = _loop_rtf(cfg, duration)
        _line(
            f"fleet sim paper loop, filter {kind}, {duration:g} s (CPU)",
            f"{new:.1f}x",
            f"{old:.1f}x ({new / old:.1f}x)",
            goal,
        )
        report(
            "sim_loop_cbf" if kind == "cbf" else "sim_loop_off",
            f"{new:.1f}x (CPU)",
            f"{old:.1f}x numpy law + filter, same run ({new / old:.1f}x)",
        )


def test_fleet_sim_whole_command(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    fleet = [sys.executable, "-m", "sitl_bridge.fleet.cli"]
    for extra in ((), ("--safety", "off")):
        out = tmp_path / ("run" + "".join(extra))
        start = time.perf_counter()
        cpu = os.times()
        subprocess.run(
            [*fleet, "sim", str(PAPER), "--out", str(out), *extra],
            env=env,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wall = time.perf_counter() - start
        end = os.times()
        used = (end.children_user - cpu.children_user) + (end.children_system - cpu.children_system)
        _line(
            f"fleet sim paper, whole command {' '.join(extra) or '(filter on)'}",
            f"{wall:.1f} s wall",
            "17.6 s (issue 11)",
            f"<= 5 s ({used:.1f} s CPU, load {os.getloadavg()[0]:.1f})",
        )
        if not extra:
            note = f"{used:.1f} s CPU incl. figure workers, load {os.getloadavg()[0]:.1f}"
            report("sim_command", f"{wall:.1f} s wall", note=note)
