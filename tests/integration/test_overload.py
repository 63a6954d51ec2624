"""A starved companion in a realtime fleet says so, holds in PX4 Hold and flies on: no flyaway.

Real processes: ``fleet sitl --realtime`` with a bridge and one companion per vehicle. Mid-flight
the follower's companion is frozen (SIGSTOP) for longer than ``[health] max_gap_s``, as a
thermal stall or a greedy process would; it must report the fault, stop flying the law, hand
the vehicle to PX4 Hold at the current point, and resume after the healthy period. From the
bridge's ground truth: no vehicle above the desired height + 0.5 m, the held vehicle within 1 m
of its hold point, no pair below the safety distance. Bounds are on positions, never on time.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.recorder import read_flight_log
from tests.conftest import REPO
from tests.integration.test_fleet_sitl import (  # noqa: F401 (port_block is a fixture)
    SAFETY_M,
    ground_truth,
    min_separation,
    port_block,
    pos,
    processes_of,
    three_vehicles,
)

pytestmark = pytest.mark.timeout(400)

ALTITUDE_M = 1.0  # conftest.minimal_fleet's take-off
MISSION_S = 24.0
STOP_AT_S = 8.0  # mission time of the freeze: converged, hovering between the leaders
FREEZE_S = 0.5  # > max_gap_s 0.15, < COM_OF_LOSS_T 1.0 (PX4's own failsafe stays out of it)


def _companion_pid(out: Path, vehicle: str) -> int | None:
    for pid in processes_of(out):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"companion.cli" in argv and vehicle.encode() in argv:
            return pid
    return None


def _last_row(out: Path, vehicle: str) -> dict[str, str]:
    logs = sorted((out / "logs" / vehicle).glob(f"{vehicle}-*Z.csv"))
    if not logs:
        return {}
    header, rows = read_flight_log(logs[-1])
    return dict(zip(header, rows[-1], strict=False)) if rows else {}


def _ready(row: dict[str, str]) -> bool:
    """Flying the law, healthy, past STOP_AT_S (the recorder flushes every second)."""
    if row.get("mode") != "flying" or row.get("health") != "ok":
        return False
    return float(row["t"]) >= STOP_AT_S


def _freeze_when_flying(proc: subprocess.Popen, out: Path, vehicle: str) -> bool:
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if _ready(_last_row(out, vehicle)):
            pid = _companion_pid(out, vehicle)
            if pid is None:
                return False
            os.kill(pid, signal.SIGSTOP)
            try:
                time.sleep(FREEZE_S)
            finally:
                os.kill(pid, signal.SIGCONT)
            return True
        time.sleep(0.2)
    return False


@pytest.fixture
def run(tmp_path, port_block):  # noqa: F811
    config = three_vehicles(tmp_path / "fleet.toml", port_block(), mission_s=MISSION_S)
    text = config.read_text().replace("start_at_s = 4.5", "start_at_s = 8.0")
    # A loaded box slows the simulator itself (bridge real-time factor 0.3 seen at load 20);
    # the watchdog would rightly call that stale (docs/companion.md). This test is about the
    # companion's own freeze, so the autopilot clock may run slow here.
    config.write_text(text + "\n[health]\nresume_after_s = 3.0\nclock_drift = 1.0\n")
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config), "--out", str(out)]
    argv += ["--realtime", "--no-sim", "--timeout", "300"]
    proc = subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        yield proc, out
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.communicate(timeout=30)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in processes_of(out):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)


def test_a_frozen_companion_holds_in_place_and_resumes(run):
    proc, out = run
    assert _freeze_when_flying(proc, out, "F1"), "F1 never flew"
    _, stderr = proc.communicate(timeout=300)
    assert "Traceback" not in stderr, stderr[-3000:]
    log = (out / "logs" / "F1.log").read_text()
    assert "loop unhealthy (gap)" in log, log[-2000:]
    assert "flying -> holding (loop unhealthy: gap)" in log, log[-2000:]
    assert "holding -> flying (loop healthy again)" in log, log[-2000:]

    truth = ground_truth(out)
    segments: list[list[tuple[float, float, float]]] = []  # F1 airborne in PX4 Hold
    previous = False
    for _, r in sorted(truth.items()):
        row = r.get("F1")
        held = row is not None and row["mode"] == "HOLD" and float(row["z"]) > 0.3
        if held and not previous:
            segments.append([])
        if held:
            segments[-1].append(pos(row))
        previous = held
    assert segments, "F1 was never in PX4 Hold in the air"
    for points in segments:
        drift = max(math.dist(p, points[0]) for p in points)
        assert drift <= 1.0, f"F1 wandered {drift:.2f} m from its hold point"

    for vid in ("L1", "L2", "F1"):
        top = max(float(r[vid]["z"]) for r in truth.values() if vid in r)
        assert top <= ALTITUDE_M + 0.5, f"{vid} climbed to {top:.2f} m"
    closest, pair, when = min_separation(truth, ("L1", "L2", "F1"), since=0.5)
    assert closest >= SAFETY_M, (closest, pair, when)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["collisions"] == 0
