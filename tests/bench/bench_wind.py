"""Cost of the wind field: µs per ``sample`` call and grid generation time. Prints, never asserts.

Run: ``.venv/bin/python -m pytest tests/bench/bench_wind.py -q -s``. Scenario: light MIL
turbulence at 3 m, 6.6 m/s mean wind, a 600 s run (the grid then spans ≈ 4 km at 7.6 cm).
"""

from __future__ import annotations

import time

import numpy as np

from sitl_bridge.wind.field import VonKarmanWind
from sitl_bridge.wind.mil_spec import mean_wind_speed, turbulence_at, w20_for

FLEETS = (1, 8, 32, 64)
CALLS = 20_000
DT = 0.01


def _make(n: int, shared: bool) -> tuple[VonKarmanWind, float]:
    t0 = time.perf_counter()
    wind = VonKarmanWind(
        n_vehicles=n,
        turbulence=turbulence_at(3.0, "light"),
        mean_speed_m_s=mean_wind_speed(3.0, w20_for("light")),
        mean_from_deg=250.0,
        start_s=0.0,
        duration_s=600.0,
        shared=shared,
    )
    return wind, time.perf_counter() - t0


def _us_per_call(wind: VonKarmanWind, n: int) -> float:
    rng = np.random.default_rng(0)
    p = rng.uniform(-20.0, 20.0, (n, 3))
    v = rng.uniform(-1.0, 1.0, (n, 3))
    for k in range(200):  # warm-up
        wind.sample(k * DT, p, v)
    best = float("inf")
    for rep in range(3):
        t0 = time.perf_counter()
        for k in range(CALLS):
            wind.sample((200 + rep * CALLS + k) * DT, p, v)
        best = min(best, (time.perf_counter() - t0) / CALLS * 1e6)
    return best


def test_sample_cost() -> None:
    print(f"\nVonKarmanWind.sample, best of 3 x {CALLS} calls")
    print(f"{'vehicles':>9} {'shared µs':>10} {'per-vehicle µs':>15}")
    for n in FLEETS:
        shared, _ = _make(n, True)
        own, _ = _make(n, False)
        print(f"{n:>9} {_us_per_call(shared, n):>10.1f} {_us_per_call(own, n):>15.1f}")


def test_grid_generation_time() -> None:
    print("\nVonKarmanWind construction (grid generation), 600 s run")
    print(f"{'mode':>12} {'vehicles':>9} {'points/ch':>10} {'MB':>7} {'seconds':>8}")
    for shared, fleets in ((True, (1,)), (False, FLEETS)):
        for n in fleets:
            wind, seconds = _make(n, shared)
            mb = wind.memory_bytes / 1e6
            mode = "shared" if shared else "per-vehicle"
            print(f"{mode:>12} {n:>9} {wind.grid_points:>10} {mb:>7.1f} {seconds:>8.3f}")
