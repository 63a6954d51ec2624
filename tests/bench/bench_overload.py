"""The paper fleet in ``fleet sitl --realtime`` under a chosen CPU load: does anything fly away?

Run: ``.venv/bin/python -m pytest tests/bench/bench_overload.py -q -s -p no:cacheprovider``.
Prints, never asserts on time. ``BENCH_OVERLOAD_BURNERS`` busy-loop processes (default 2, one per
core of this box; ``0`` = only the fleet's own load) run pinned round-robin to the CPUs while
``configs/paper.toml`` flies with its mission cut to ``BENCH_OVERLOAD_SECONDS`` (default 30),
on ports 25500-25907 (tests/bench/sitl_fleet.py).

Printed: ``loop_ms`` p50/p99 over every companion's flying rows (LOCAL_POSITION_NED off the
socket -> setpoint sent), deadline misses (rows starting over a period late), the watchdog's
unhealthy events (``loop unhealthy`` log lines, preflight included; each in flight is a PX4
Hold) and the share of rows it judged unhealthy, the largest distance from the desired point
while flying (from ``SETTLE_S`` on: followers start up to 2.4 m from their containment points)
and from the hold point while holding (flight logs), the largest height above the highest
desired height (bridge ground truth against each vehicle's flight-log ``zd``), the closest
airborne pair, containment RMS and the run's failures. ``report(run_dir, ids, period_ms)``
scores any ``fleet sitl`` run directory.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from companion.recorder import read_flight_log
from tests.bench.machine import describe
from tests.bench.sitl_fleet import column, fleet_file, load

REPO = Path(__file__).resolve().parents[2]
SECONDS = float(os.environ.get("BENCH_OVERLOAD_SECONDS", "30"))
BURNERS = int(os.environ.get("BENCH_OVERLOAD_BURNERS", "2"))
BASE_PORT = 25500
SETTLE_S = 10.0
"""The paper's settle time: from here the desired path is where a vehicle must be."""


def _burn(cpu: int) -> None:
    with_affinity = hasattr(os, "sched_setaffinity")
    if with_affinity:
        os.sched_setaffinity(0, {cpu})
    while True:
        pass


def _truth(out: Path) -> dict[str, np.ndarray]:
    """Ground truth per vehicle: (t, x, y, z) rows."""
    import csv

    rows: dict[str, list[tuple[float, ...]]] = {}
    with (out / "bridge" / "states.csv").open(newline="") as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(r["vehicle"], []).append(
                (float(r["t"]), float(r["x"]), float(r["y"]), float(r["z"]))
            )
    return {k: np.array(v) for k, v in rows.items()}


def _closest(truth: dict[str, np.ndarray]) -> float:
    ids = sorted(truth)
    n = min(len(truth[v]) for v in ids)
    p = np.stack([truth[v][:n, 1:4] for v in ids])  # (vehicles, samples, 3)
    airborne = (p[:, :, 2] > 0.3).all(axis=0)
    best = math.inf
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            d = np.linalg.norm(p[i] - p[j], axis=1)[airborne]
            if d.size:
                best = min(best, float(d.min()))
    return best


def _flight_log(out: Path, vid: str) -> tuple[list[str], list[list[str]]]:
    logs = sorted((out / "logs" / vid).glob(f"{vid}-*Z.csv"))
    return read_flight_log(logs[-1]) if logs else ([], [])


def _deviations(header, rows, off_path: float, off_hold: float) -> tuple[float, float]:
    """Largest distance of the vehicle (its flight log's own state) from its desired point
    while flying the law, and from where each hold began while holding (issue 15's 1 m)."""
    col = {name: header.index(name) for name in ("t", "mode", "x", "y", "z", "xd", "yd", "zd")}
    hold_at = None
    for r in rows:
        if len(r) != len(header):
            continue
        try:
            p = np.array([float(r[col[k]]) for k in ("x", "y", "z")])
            d = np.array([float(r[col[k]]) for k in ("xd", "yd", "zd")])
        except ValueError:
            continue
        mode = r[col["mode"]]
        if mode == "holding":
            hold_at = p if hold_at is None else hold_at
            off_hold = max(off_hold, float(np.linalg.norm(p - hold_at)))
            continue
        hold_at = None
        settled = float(r[col["t"]]) >= SETTLE_S if r[col["t"]] not in ("", "nan") else False
        if mode == "flying" and settled and np.isfinite(d).all():
            off_path = max(off_path, float(np.linalg.norm(p - d)))
    return off_path, off_hold


def report(out: Path, ids: list[str], period_ms: float) -> dict:
    """The figures of one run directory (see the module docstring)."""
    loop_ms, late, unhealthy, rows_n, holds, excess = [], 0, 0, 0, {}, -math.inf
    off_path, off_hold = 0.0, 0.0
    truth = _truth(out)
    for vid in ids:
        header, rows = _flight_log(out, vid)
        if not header:
            continue
        loop_ms += list(column(header, rows, "loop_ms", "flying"))
        late += int((column(header, rows, "late_ms", "flying") > period_ms).sum())
        if "health" in header:
            k = header.index("health")
            flying = [r for r in rows if len(r) == len(header) and r[header.index("mode")] != ""]
            unhealthy += sum(1 for r in flying if r[k] not in ("ok", ""))
            rows_n += len(flying)
        text = (out / "logs" / f"{vid}.log").read_text(errors="replace")
        holds[vid] = text.count("loop unhealthy")
        off_path, off_hold = _deviations(header, rows, off_path, off_hold)
        zd = column(header, rows, "zd")
        zd = zd[np.isfinite(zd)]
        if vid in truth and zd.size:
            excess = max(excess, float(truth[vid][:, 3].max() - zd.max()))
    metrics = (
        json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    )
    a = np.array(loop_ms)
    return {
        "loop_ms_p50": float(np.percentile(a, 50)) if a.size else math.nan,
        "loop_ms_p99": float(np.percentile(a, 99)) if a.size else math.nan,
        "deadline_misses": late,
        "unhealthy_events": holds,
        "unhealthy_rows_pct": 100.0 * unhealthy / rows_n if rows_n else math.nan,
        "max_height_excess_m": excess,
        "max_off_desired_path_m": off_path,
        "max_off_hold_point_m": off_hold,
        "closest_pair_m": _closest(truth) if truth else math.nan,
        "containment_rms_m": metrics.get("containment_error_rms_m"),
        "failures": metrics.get("failures", []),
    }


def test_paper_fleet_realtime_under_load(tmp_path):
    source = (REPO / "configs" / "paper.toml").read_text()
    config = fleet_file(source, tmp_path / "paper.toml", BASE_PORT, SECONDS, {})
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    burners = [
        multiprocessing.Process(target=_burn, args=(cpus[k % len(cpus)],), daemon=True)
        for k in range(BURNERS)
    ]
    print(f"\n{describe()}; {BURNERS} burner(s); before: {load()}")
    for b in burners:
        b.start()
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config), "--out", str(out)]
    argv += ["--realtime", "--no-sim", "--timeout", str(SECONDS + 240)]
    try:
        done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, check=False)
    finally:
        for b in burners:
            b.kill()
            b.join(5)
    print(f"after: {load()}; fleet sitl exited {done.returncode}")
    if done.returncode not in (0, 1):
        print(done.stderr[-2000:])
    ids = [line.split('"')[1] for line in source.splitlines() if line.startswith("id = ")]
    figures = report(out, ids, 10.0)
    for key, value in figures.items():
        print(f"  {key}: {value}")
