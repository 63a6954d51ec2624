"""Eight ``companion`` processes against ``sitl-bridge --realtime``: deadlines, latency, memory.

Run: ``.venv/bin/python -m pytest tests/bench/bench_companion.py -q -s -p no:cacheprovider``.
Prints, never asserts on time. The paper's fleet (8 vehicles, 100 Hz control, safety filter on)
with its mission cut to ``BENCH_COMPANION_SECONDS`` (default 25) and its ports moved to
25000-25407 (tests/bench/sitl_fleet.py), flown through ``sitl_bridge.fleet.sitl`` on the wall
clock: bridge, then one process per vehicle, each with its flight recorder on.

Per companion, from its flight log (companion/recorder.py, columns in docs/companion.md):
control-loop deadline misses (steps that started more than one control period late,
``late_ms``; count and fraction of the steps), and the latency from a LOCAL_POSITION_NED coming
off the socket to the SET_POSITION_TARGET_LOCAL_NED it produced being sent: ``loop_ms`` of the
first step that used that state (a new ``state_boot_ms``; p50 / p99 / max; in real time this
includes the wait for the next tick, up to one period). Steps that found no new state reuse
the last one; their ``loop_ms`` is that state's age at the send, printed apart. Over the
``flying`` steps, and misses also over every step the process ran. From /proc/<pid>/status,
sampled every 0.5 s: peak RSS (VmHWM) and steady RSS (median VmRSS while the mission runs);
CPU from /proc/<pid>/stat over the mission.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from sitl_bridge.fleet.sitl import ports_in_use
from tests.bench.goals import report
from tests.bench.machine import describe
from tests.bench.sitl_fleet import column, fleet_file, fly, load
from tests.conftest import PAPER

SECONDS = float(os.environ.get("BENCH_COMPANION_SECONDS", "25"))
BASE_PORT = 25000
ATTEMPTS = 3


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def _flew(flight, vid: str) -> bool:
    header, rows = flight.flight_log(vid)
    return bool(rows) and column(header, rows, "loop_ms", "flying").size > 0


def _timing(header: list[str], rows: list[list[str]], mode: str | None, period_ms: float) -> dict:
    lat = column(header, rows, "loop_ms", mode)
    late = column(header, rows, "late_ms", mode)
    boot = column(header, rows, "state_boot_ms", mode)
    fresh = np.r_[True, boot[1:] != boot[:-1]] if boot.size else np.zeros(0, bool)
    return {
        "steps": lat.size,
        "misses": int((late > period_ms).sum()),
        "late": late,
        "first": lat[fresh],
        "reused": lat[~fresh],
    }


def _ms(a: np.ndarray, q: float | None = None) -> str:
    if not a.size:
        return "-"
    return f"{(a.max() if q is None else np.percentile(a, q)):.2f}"


@pytest.mark.timeout(900)
def test_companion_deadlines_latency_memory(tmp_path):
    config = fleet_file(PAPER.read_text(), tmp_path / "fleet.toml", BASE_PORT, SECONDS, {})
    print(f"\nmachine: {describe()}")
    for attempt in range(1, ATTEMPTS + 1):
        print(f"attempt {attempt}, before: {load()}")
        flight = fly(config, tmp_path / f"run{attempt}", lockstep=False)
        run = flight.run
        print(f"after: {load()}")
        if all(_flew(flight, vid) for vid in run.config.ids):
            break
        # On a loaded machine a companion can miss its preflight deadlines (parameter echo,
        # health) and refuse to fly; that flight measures nothing, so fly again.
        print(f"  not every companion flew, flying again: {run.failures}")
        for vid in run.config.ids:
            if not _flew(flight, vid):
                lines = run.children[vid].log.read_text(errors="replace").splitlines()
                print(f"  {vid}: {next((x for x in lines if 'ERROR' in x), lines[-1:])}")
    rate = run.config.controller.rate_hz
    period_ms = 1e3 / rate
    print(
        f"sitl-bridge --realtime + {len(run.children)} companions, paper fleet, "
        f"{rate:g} Hz control (period {period_ms:g} ms), mission {SECONDS:g} s; "
        f"harness wall {run.wall_s:.1f} s; failures: {run.failures or 'none'}"
    )
    print(
        "  flying steps | deadline misses (late > 1 period), late p99 | receipt -> setpoint "
        "of each new state p50/p99/max | age of a reused state p99/max | every step: misses"
    )
    flying, every = [], []
    for vid in run.config.ids:
        header, rows = flight.flight_log(vid)
        assert rows, f"{vid}: no flight log rows (see {run.children[vid].log})"
        f, a = _timing(header, rows, "flying", period_ms), _timing(header, rows, None, period_ms)
        assert f["steps"], f"{vid}: never flew (see {run.children[vid].log})"
        flying.append(f)
        every.append(a)
        print(
            f"  {vid:<3} {f['steps']:>5} steps | {f['misses']:>4} misses "
            f"({100 * f['misses'] / f['steps']:5.2f} %), late p99 {_ms(f['late'], 99):>6} ms | "
            f"{f['first'].size:>5} new states: {_ms(f['first'], 50):>6} / "
            f"{_ms(f['first'], 99):>6} / {_ms(f['first']):>6} ms | {f['reused'].size:>5} reused: "
            f"{_ms(f['reused'], 99):>6} / {_ms(f['reused']):>6} ms | "
            f"{a['misses']:>4} of {a['steps']:>5} ({100 * a['misses'] / a['steps']:.2f} %)"
        )
    steps = sum(f["steps"] for f in flying)
    misses = sum(f["misses"] for f in flying)
    first = np.concatenate([f["first"] for f in flying])
    reused = np.concatenate([f["reused"] for f in flying])
    a_steps, a_misses = sum(a["steps"] for a in every), sum(a["misses"] for a in every)
    print(
        f"  fleet, flying: {steps} steps, {misses} deadline misses ({100 * misses / steps:.2f} %);"
        f" receipt -> setpoint over {first.size} new states p50 {_ms(first, 50)} ms, p99 "
        f"{_ms(first, 99)} ms, max {_ms(first)} ms; {reused.size} steps "
        f"({100 * reused.size / steps:.0f} %) found no new state (age p99 {_ms(reused, 99)} ms);"
        f" every step: {a_misses} misses of {a_steps} ({100 * a_misses / a_steps:.2f} %)"
    )
    print("  memory and CPU per companion: peak RSS (VmHWM) | steady RSS | CPU over the mission")
    for vid in run.config.ids:
        print(
            f"  {vid:<3} {flight.hwm_kb.get(vid, 0) / 1024:6.1f} MB | "
            f"{flight.steady_rss_kb(vid, 0.0, SECONDS) / 1024:6.1f} MB | "
            f"{100 * flight.cpu_fraction(vid, 0.0, SECONDS):4.0f} % of one core"
        )
    hwm = np.array([flight.hwm_kb.get(v, 0) for v in run.config.ids]) / 1024
    steady = np.array([flight.steady_rss_kb(v, 0.0, SECONDS) for v in run.config.ids]) / 1024
    cpu = sum(flight.cpu_fraction(v, 0.0, SECONDS) for v in run.config.ids)
    print(
        f"  fleet: peak RSS {hwm.min():.1f}-{hwm.max():.1f} MB (mean {hwm.mean():.1f}), steady "
        f"{np.nanmin(steady):.1f}-{np.nanmax(steady):.1f} MB; CPU over the mission: bridge "
        f"{100 * flight.cpu_fraction('bridge', 0.0, SECONDS):.0f} % of one core, companions "
        f"{100 * cpu:.0f} % in all"
    )

    per = np.array([flight.cpu_fraction(v, 0.0, SECONDS) for v in run.config.ids])
    report("companion_cpu", f"{100 * np.nanmean(per):.1f} %", note=f"{rate:g} Hz, {load()}")
    report("companion_tick", f"{1e3 * np.nanmean(per) / rate:.2f} ms", note="CPU / rate, not p50")
    busy = ports_in_use(run.config)
    assert not busy, f"ports still bound after teardown: {busy}"
