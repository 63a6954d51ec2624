"""Cost of the 6-DOF plant: µs per ``plant.step(0.01, wind)`` call. Prints, never asserts.

Run: ``.venv/bin/python -m pytest tests/bench/bench_physics.py -q -s``. One call is one 10 ms
control period: one 100 Hz position update, 2–3 attitude updates and ten 1 kHz rate/mixer/RK4
steps per vehicle, all in a single numba call. Vehicles hover under position hold in a steady
wind so that every loop does real work. Targets: ≤ 30 µs for 8 vehicles, ~linear growth.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from sitl_bridge.vehicle.plant import SixDofPlant, warm_up

FLEETS = (1, 8, 16, 32, 64)
CALLS = 5_000
REPEATS = 5
DT = 0.01


def _us_per_step(n: int) -> float:
    plant = SixDofPlant(n)
    positions = np.column_stack([np.arange(n) * 2.0, np.zeros(n), np.full(n, 2.0)])
    plant.reset(positions, np.zeros(n))
    wind = np.tile([1.5, -0.5, 0.0], (n, 1))
    for _ in range(200):
        plant.step(DT, wind)
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        for _ in range(CALLS):
            plant.step(DT, wind)
        best = min(best, (time.perf_counter() - start) / CALLS)
    return best * 1e6


def test_plant_step_cost():
    start = time.perf_counter()
    warm_up()
    print(f"\nwarm-up (numba cache load or compile): {time.perf_counter() - start:.2f} s")
    machine = f"processor={platform.processor()!r} ({platform.machine()})"
    print(f"machine: {machine}, {os.cpu_count()} CPUs")
    print(f"{'vehicles':>8} {'µs/step':>9} {'µs/vehicle':>11} {'real-time factor':>17}")
    for n in FLEETS:
        us = _us_per_step(n)
        print(f"{n:>8} {us:>9.1f} {us / n:>11.2f} {DT * 1e6 / us:>16.0f}x")
