"""The recorder on a real disk: rows appear within flush_s, and SIGKILL loses at most ~1 s."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

import pytest

from companion.recorder import FlightRecorder, RecorderSettings, StepRecord, read_flight_log
from tests.conftest import REPO

pytestmark = pytest.mark.timeout(120)
IDS = ("L1", "L2", "F1")


def _step(t: float) -> StepRecord:
    return StepRecord(t, "formation", (t, 0.0, 1.0), (0.1, 0.0, 0.0), 0.0, 0.0)


def _last_t(path) -> float | None:
    _, rows = read_flight_log(path)
    return float(rows[-1][0]) if rows else None


async def test_rows_reach_the_disk_within_flush_s_while_recording_goes_on(tmp_path) -> None:
    flush_s = 0.25
    settings = RecorderSettings(dir=tmp_path, flush_s=flush_s)
    async with FlightRecorder(settings, IDS, "F1") as rec:
        lags = []
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 2.0:  # a 100 Hz control loop
            rec.record(_step(k * 0.01))
            written_at = time.monotonic()
            k += 1
            if k % 25 == 0:
                # How long until this row is readable from another file handle?
                target = (k - 1) * 0.01
                while (_last_t(rec.path) or -1.0) < target - 1e-9:
                    await asyncio.sleep(0.01)
                    rec.record(_step(k * 0.01))
                    k += 1
                lags.append(time.monotonic() - written_at)
            await asyncio.sleep(0.01)
    print(f"\nrow visible on disk after: max {max(lags) * 1e3:.0f} ms (flush_s {flush_s} s)")
    assert max(lags) <= flush_s + 0.5  # margin for a busy machine
    _, rows = read_flight_log(rec.path)
    assert len(rows) == k and rec.stats().written_rows == k


WRITER = """
import sys, time
from pathlib import Path
from companion.recorder import FlightRecorder, RecorderSettings, StepRecord

rec = FlightRecorder(RecorderSettings(dir=Path(sys.argv[1]), flush_s=float(sys.argv[2])),
                     ("L1", "L2", "F1"), "F1").open()
print(rec.path, flush=True)
k = 0
while True:
    t = k * 0.01
    rec.record(StepRecord(t, "formation", (t, 0.0, 1.0), (0.1, 0.0, 0.0), 0.0, 0.0))
    print(t, flush=True)
    k += 1
    time.sleep(0.01)
"""


@pytest.mark.parametrize("flush_s", [0.5, 1.0])
def test_sigkill_loses_at_most_the_last_second(tmp_path, flush_s) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path), str(flush_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=REPO,
        text=True,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path, proc.stderr.read()
        reported = 0.0
        while reported < 2.3:  # let it record for a while, across several flushes
            reported = float(proc.stdout.readline())
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        rest = proc.stdout.read().split()  # everything it recorded before dying
        last_recorded = float(rest[-1]) if rest else reported
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()
    header, rows = read_flight_log(path)
    assert header[0] == "t" and rows
    on_disk = float(rows[-1][0])
    print(f"\nflush_s {flush_s}: recorded up to t = {last_recorded:.2f}, on disk {on_disk:.2f}")
    # Rows are recorded at 100 Hz of mission time, roughly wall time: the loss is at most one
    # flush period of rows (plus one step).
    assert last_recorded - on_disk <= max(flush_s, 1.0) + 0.02
    ts = [float(r[0]) for r in rows]
    assert all(abs(t - k * 0.01) < 1e-9 for k, t in enumerate(ts))  # no hole, no duplicate
