"""`fleet sim` speed: controller step per vehicle and real-time factors. Prints, never asserts.

Run: ``make bench`` or ``.venv/bin/python -m pytest tests/bench/bench_fleet_sim.py -q -s``.
Goals (issue 2): paper scenario on the 6-DOF plant >= 50x real time on one core (10x floor);
the 16/32/64-vehicle fleets come from ``fleet new`` (leaders = vehicles / 4, 50 Hz control).
"""

from __future__ import annotations

import time

import numpy as np

from companion.config import build_graph, build_mission, load_fleet_config, parse_fleet_config
from companion.control.formation_containment import FleetState, FormationContainmentController
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.generator import generate
from sitl_bridge.fleet.sim import RunOptions, simulate, with_safety_filter
from sitl_bridge.vehicle.plant import warm_up
from tests.bench.machine import describe
from tests.conftest import PAPER


def _controller_us(cfg, agents, steps=3000) -> float:
    ctl = FormationContainmentController(
        build_graph(cfg), build_mission(cfg), cfg.controller, agents=agents
    )
    n = len(cfg.vehicles)
    state = FleetState.zeros(n)
    state.position[:] = [v.initial[:3] for v in cfg.vehicles]
    rng = np.random.default_rng(0)
    state.position += rng.normal(0, 0.1, (n, 3))
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for k in range(steps):
            ctl.step(0.01 * k, state, 0.01)
        best = min(best, (time.perf_counter() - start) / steps)
    return best * 1e6


def test_controller_step_time():
    warm_up()
    cfg = load_fleet_config(PAPER)
    print(f"\nmachine: {describe()}")
    one = _controller_us(cfg, [0])
    lead = _controller_us(cfg, [4])
    fleet = _controller_us(cfg, None)
    print(f"controller step, one follower (companion): {one:7.1f} us")
    print(f"controller step, one leader (companion):   {lead:7.1f} us")
    print(
        f"controller step, whole 8-vehicle fleet:    {fleet:7.1f} us "
        f"({fleet / 8:.1f} us per vehicle)"
    )


def _rtf(cfg, duration=None) -> tuple[float, float]:
    sim = load_simulation_config(cfg)
    run = simulate(cfg, sim, RunOptions(duration_s=duration))
    return run.sim_time_s / run.wall_time_s, run.wall_time_s


def test_fleet_sim_real_time_factor():
    warm_up()
    print(f"\nmachine: {describe()}")
    paper = load_fleet_config(PAPER)
    for kind in ("off", "cbf"):
        rtf, wall = _rtf(with_safety_filter(paper, kind))
        print(
            f"paper scenario, 8 vehicles, 6-DOF, 100 Hz control, safety filter {kind:>3}: "
            f"{rtf:6.1f}x real time ({wall:.2f} s for {paper.mission.duration_s:g} s)"
        )
    for total in (16, 32, 64):
        m = total // 4
        fleet = parse_fleet_config(__import__("tomllib").loads(generate(m, total - m)))
        for kind in ("off", "cbf"):
            rtf, wall = _rtf(with_safety_filter(fleet, kind), duration=30.0)
            print(
                f"generated fleet, {total:2d} vehicles ({m} leaders), 50 Hz control, "
                f"safety filter {kind:>3}: {rtf:6.1f}x real time ({wall:.2f} s for 30 s)"
            )
