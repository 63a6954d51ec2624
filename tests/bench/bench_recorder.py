"""Flight recorder costs: µs per row on the control loop's side, and what the writer thread
spends per flush (write + fsync). Prints, never asserts on time.

Run: ``.venv/bin/python -m pytest tests/bench/bench_recorder.py -q -s``.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from companion.recorder import FlightRecorder, RecorderSettings, StepRecord
from tests.bench.machine import describe

IDS = tuple(f"V{k}" for k in range(8))


def _step(k: int) -> StepRecord:
    t = k * 0.01
    return StepRecord(
        t,
        "formation",
        np.array([t, 1.0, 1.5]),
        np.array([0.1, 0.0, math.nan]),
        0.3,
        0.01,
        np.array([1.0, 2.0, 1.5, 0.3]),
        np.array([0.01, -0.02, 0.0, 0.001]),
        np.array([0.1, 0.2, 0.3, 0.4]),
        np.array([0.8, 0.8, 0.9, 0.5]),
        np.array([0.1, -0.2, 0.05, 0.0]),
        0.02,
        np.array([False, False, True, False]),
        np.full(len(IDS), 0.02),
        "nominal",
        0.4,
    )


def _burst(tmp_path, fsync: bool, rows: int = 20_000) -> tuple[np.ndarray, FlightRecorder]:
    rec = FlightRecorder(RecorderSettings(dir=tmp_path, fsync=fsync, flush_s=0.5), IDS, "V0")
    steps = [_step(k) for k in range(rows)]
    times = np.empty(rows)
    with rec:
        for k, step in enumerate(steps):
            t0 = time.perf_counter()
            rec.record(step)
            times[k] = time.perf_counter() - t0
    return times * 1e6, rec


def test_record_cost(tmp_path) -> None:
    print(f"\nFlightRecorder.record ({describe()}), {len(IDS)}-vehicle fleet")
    for fsync in (False, True):
        us, rec = _burst(tmp_path / f"fsync{fsync}", fsync)
        if not fsync:
            print(f"  {len(rec.columns)} columns")
        st = rec.stats()
        size = rec.path.stat().st_size
        print(
            f"  burst of {len(us)} rows, fsync {'on ' if fsync else 'off'}: "
            f"p50 {np.percentile(us, 50):.1f} µs, p99 {np.percentile(us, 99):.1f} µs, "
            f"max {us.max():.0f} µs; {size / len(us):.0f} bytes/row; writer: {st.flushes} "
            f"writes, longest {st.max_write_s * 1e3:.1f} ms (off the loop)"
        )


async def _paced(tmp_path, seconds: float = 5.0, hz: float = 100.0) -> tuple[np.ndarray, float]:
    rec = FlightRecorder(RecorderSettings(dir=tmp_path, fsync=True, flush_s=0.5), IDS, "V0")
    times = []
    async with rec:
        t_start = time.monotonic()
        k = 0
        while time.monotonic() - t_start < seconds:
            step = _step(k)
            t0 = time.perf_counter()
            rec.record(step)
            times.append(time.perf_counter() - t0)
            k += 1
            await asyncio.sleep(max(0.0, t_start + k / hz - time.monotonic()))
    return np.asarray(times) * 1e6, rec.stats().max_write_s


def test_record_cost_in_a_paced_loop(tmp_path) -> None:
    us, max_write = asyncio.run(_paced(tmp_path))
    p50, p99 = np.percentile(us, [50, 99])
    print(
        f"\n100 Hz asyncio loop for 5 s with fsync every 0.5 s: record() p50 {p50:.1f} µs, "
        f"p99 {p99:.1f} µs, max {us.max():.0f} µs; longest write+fsync in the writer thread "
        f"{max_write * 1e3:.1f} ms"
    )
