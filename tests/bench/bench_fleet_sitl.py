"""``fleet sitl`` in lockstep: real-time factor of 8, 16, 32 and 64 real processes per drone.

Run: ``.venv/bin/python -m pytest tests/bench/bench_fleet_sitl.py -q -s -p no:cacheprovider``.
Prints, never asserts on time. Fleets from ``fleet new`` (4+4, 4+12, 8+24, 16+48 leaders +
followers, 50 Hz control, safety filter on), the mission cut to ``BENCH_FLEET_SITL_SECONDS``
(default 10: take-off and formation hold), ports in 26000-29463 (tests/bench/sitl_fleet.py).
Each flies through ``sitl_bridge.fleet.sitl`` with ``--lockstep``: one bridge, one companion
process per vehicle. ``[sitl] lockstep_timeout_s`` is raised to 5 s so that a companion
starved of CPU slows the clock instead of being detached (a detached one would make the factor
look better than the fleet is); detaches are printed anyway (every companion but the last is
detached once at the end, when it has landed and exited: the bridge then waits that timeout
for it, which lengthens the tail but not the mission).

Printed per size: the mission's real-time factor (mission seconds per wall second over the
flight-log rows with 0 <= t <= duration; median over the companions), the bridge's own factor
over its whole run (start-up wait and landing included), wall times, CPU of the bridge and of
all companions over the mission (/proc/<pid>/stat, in cores), and memory per companion (peak
RSS from VmHWM, steady RSS the median VmRSS during the mission). ``BENCH_FLEET_SITL_SIZES``
picks sizes (e.g. ``8,16``); ``BENCH_FLEET_SITL_TIMEOUT`` bounds each flight's wall time
(default 1200 s): a flight that does not finish prints what it measured and why.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from sitl_bridge.fleet.generator import generate
from sitl_bridge.fleet.sitl import ports_in_use
from tests.bench.goals import report
from tests.bench.machine import describe
from tests.bench.sitl_fleet import fleet_file, fly, load, mission_rtf
from tests.conftest import PAPER

SECONDS = float(os.environ.get("BENCH_FLEET_SITL_SECONDS", "10"))
TIMEOUT = float(os.environ.get("BENCH_FLEET_SITL_TIMEOUT", "1200"))
FLEETS = {8: (4, 4, 26000), 16: (4, 12, 27000), 32: (8, 24, 28000), 64: (16, 48, 29000)}
SIZES = [int(x) for x in os.environ.get("BENCH_FLEET_SITL_SIZES", "8,16,32,64").split(",")]


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.timeout(TIMEOUT + 600)
def test_fleet_sitl_lockstep_real_time_factor(tmp_path, n):
    leaders, followers, base = FLEETS[n]
    # Generated for 40 s so the lemniscate starts at 10 s: cut to 10 s, only the take-off stays.
    text = generate(leaders, followers, duration_s=40.0)
    sitl = {"lockstep_timeout_s": 5.0, "lockstep_start_timeout_s": 600.0}
    config = fleet_file(text, tmp_path / "fleet.toml", base, SECONDS, sitl)
    print(f"\nmachine: {describe()}; before: {load()}")
    started = time.monotonic()
    flight = fly(config, tmp_path / "run", lockstep=True, wall_timeout_s=TIMEOUT)
    run = flight.run
    print(f"after: {load()}")
    ids = run.config.ids
    rtfs = []
    for vid in ids:
        header, rows = flight.flight_log(vid)
        if rows:
            rtfs.append(mission_rtf(header, rows, SECONDS))
    rtfs = np.array([r for r in rtfs if np.isfinite(r)])
    stats_path = run.options.out / "bridge" / "bridge_stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    companions = stats.get("lockstep", {}).get("companions", {})
    detaches = sum(c.get("detaches", 0) for c in companions.values())
    first_t0 = next((s.wall for s in flight.samples if s.mission_t >= 0.0), None)
    startup = f"{first_t0 - started:.1f} s" if first_t0 is not None else "never reached t = 0"
    reached = max((s.mission_t for s in flight.samples), default=float("nan"))
    print(
        f"fleet sitl --lockstep, {n} vehicles ({leaders} leaders + {followers} followers), "
        f"{run.config.controller.rate_hz:g} Hz lockstep steps, mission {SECONDS:g} s: "
        f"harness wall {run.wall_s:.1f} s (start to mission t = 0: {startup}; "
        f"last mission time seen {reached:.1f} s); failures: {run.failures or 'none'}"
    )
    if rtfs.size:
        print(
            f"  mission real-time factor {np.median(rtfs):.3f}x "
            f"({rtfs.min():.3f}-{rtfs.max():.3f} over {rtfs.size} companions' logs)"
        )
        if n == 16:
            report("sitl_16", f"{np.median(rtfs):.2f}x", note=f"{SECONDS:g} s mission, {load()}")
    else:
        print("  mission real-time factor: not measured (no flight-log rows in the mission)")
    if stats:
        sim, wall = stats["sim_time_s"], stats["wall_time_s"]
        print(
            f"  bridge: {sim:.1f} s simulated in {wall:.1f} s wall = {sim / wall:.3f}x over its "
            f"whole run (start-up wait and landing included); waited "
            f"{stats['lockstep']['wait_wall_s']:.1f} s for answers; {detaches} detaches (each "
            f"companion but the last is detached once after it lands and exits: {n - 1} expected)"
        )
    cpu_bridge = flight.cpu_fraction("bridge", 0.0, SECONDS)
    cpu_companions = np.array([flight.cpu_fraction(v, 0.0, SECONDS) for v in ids])
    print(
        f"  CPU over the mission: bridge {cpu_bridge:.2f} cores, companions "
        f"{np.nansum(cpu_companions):.2f} cores in all ({np.nanmean(cpu_companions):.3f} each)"
    )
    hwm = np.array([flight.hwm_kb.get(v, np.nan) for v in ids], float) / 1024
    steady = np.array([flight.steady_rss_kb(v, 0.0, SECONDS) for v in ids]) / 1024
    if np.isfinite(hwm).any():
        print(
            f"  memory per companion: peak RSS (VmHWM) {np.nanmin(hwm):.1f}-{np.nanmax(hwm):.1f}"
            f" MB (mean {np.nanmean(hwm):.1f}), steady RSS "
            f"{np.nanmin(steady) if np.isfinite(steady).any() else float('nan'):.1f}-"
            f"{np.nanmax(steady) if np.isfinite(steady).any() else float('nan'):.1f} MB; "
            f"{np.nansum(hwm):.0f} MB peak for the {n} companions"
        )
    busy = ports_in_use(run.config)
    assert not busy, f"ports still bound after teardown: {busy}"


PAPER_SECONDS = float(os.environ.get("BENCH_FLEET_SITL_PAPER_SECONDS", "20"))


@pytest.mark.timeout(TIMEOUT + 600)
def test_fleet_sitl_lockstep_paper_fleet_real_time_factor(tmp_path):
    """The paper fleet (8 vehicles, 100 Hz, filter on), its mission cut to PAPER_SECONDS."""
    sitl = {"lockstep_timeout_s": 5.0, "lockstep_start_timeout_s": 600.0}
    config = fleet_file(PAPER.read_text(), tmp_path / "paper.toml", 25500, PAPER_SECONDS, sitl)
    print(f"\nmachine: {describe()}; before: {load()}")
    flight = fly(config, tmp_path / "run", lockstep=True, wall_timeout_s=TIMEOUT)
    rtfs = []
    for vid in flight.run.config.ids:
        header, rows = flight.flight_log(vid)
        if rows:
            rtfs.append(mission_rtf(header, rows, PAPER_SECONDS))
    rtfs = np.array([r for r in rtfs if np.isfinite(r)])
    print(f"after: {load()}; failures: {flight.run.failures or 'none'}")
    if rtfs.size:
        report(
            "sitl_paper",
            f"{np.median(rtfs):.2f}x",
            note=f"{PAPER_SECONDS:g} s of the mission, {rtfs.min():.2f}-{rtfs.max():.2f}, {load()}",
        )
    else:
        print("paper fleet: mission real-time factor not measured (no flight-log rows)")
    busy = ports_in_use(flight.run.config)
    assert not busy, f"ports still bound after teardown: {busy}"
