"""Shared pieces of the process-fleet benchmarks: a fleet file on given ports, one flight through
``sitl_bridge.fleet.sitl`` with /proc sampled meanwhile, and figures from the flight logs.

Ports are fixed, not picked by the OS: every benchmark of this kind stays inside 25000-29999
(other suites fly fleets on this machine at the same time on other ranges). Vehicle k uses
``base + k`` for its companion's MAVLink port, ``base + 200 + k`` for the bridge's endpoint and
``base + 400 + k`` for its mesh port; GCS links and MQTT stay off.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.recorder import read_flight_log
from sitl_bridge.fleet.sitl import SitlOptions, SitlRun, run_processes, start_run
from sitl_bridge.fleet.sitl.watch import latest_time as _latest_time
from sitl_bridge.toml_write import dumps
from tools.proc_cpu import cpu_seconds
from tools.proc_cpu import stat as proc_stat

PORT_RANGE = (25000, 29999)


def fleet_file(source_text: str, path: Path, base: int, duration_s: float, sitl: dict) -> Path:
    """``source_text`` (a fleet file) with its mission cut to ``duration_s`` and ports moved."""
    data = tomllib.loads(source_text)
    n = len(data["vehicles"])
    assert PORT_RANGE[0] <= base and base + 400 + n - 1 <= PORT_RANGE[1], "ports out of range"
    mission = data["mission"]
    mission["duration_s"] = float(duration_s)
    mission["segments"] = [s for s in mission.get("segments", []) if s["start_s"] < duration_s]
    formations = [f for f in mission.get("formations", []) if f["start_s"] < duration_s]
    mission["formations"] = formations or mission["formations"][:1]
    for k, v in enumerate(data["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
        v.pop("mesh", None)
    data["mesh"] = {**data.get("mesh", {}), "host": "127.0.0.1", "base_port": base + 400}
    data["sitl"] = {
        **data.get("sitl", {}),
        "bind_host": "127.0.0.1",
        "bind_base_port": base + 200,
        "gcs": False,
        **sitl,
    }
    data.pop("mqtt", None)
    path.write_text(dumps(data, header=f"benchmark fleet, ports {base}..{base + 400 + n - 1}"))
    return path


@dataclass
class ProcSample:
    wall: float
    mission_t: float
    cpu_s: dict[int, float]
    rss_kb: dict[int, int]
    hwm_kb: dict[int, int]


@dataclass
class Flight:
    run: SitlRun
    samples: list[ProcSample] = field(default_factory=list)
    hwm_kb: dict[str, int] = field(default_factory=dict)
    """Peak RSS per companion (last VmHWM read while it lived)."""
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds per process ("bridge" and every companion) at its last sample."""

    def pid_of(self) -> dict[str, int]:
        out = {vid: c.proc.pid for vid, c in self.run.children.items()}
        if self.run.bridge is not None and self.run.bridge.proc is not None:
            out["bridge"] = self.run.bridge.pid
        return out

    def flight_log(self, vid: str) -> tuple[list[str], list[list[str]]]:
        d = self.run.children[vid].flight_log_dir
        logs = sorted(p for p in d.glob(f"{vid}-*.csv") if not p.name.endswith(".events.csv"))
        return read_flight_log(logs[-1]) if logs else ([], [])

    def window(self, t0: float, t1: float) -> list[ProcSample]:
        return [s for s in self.samples if t0 <= s.mission_t <= t1]

    def cpu_fraction(self, name: str, t0: float, t1: float) -> float:
        """Share of one core ``name`` used while mission time went from t0 to t1."""
        pid = self.pid_of().get(name)
        w = [s for s in self.window(t0, t1) if pid in s.cpu_s]
        if len(w) < 2 or w[-1].wall <= w[0].wall:
            return float("nan")
        return (w[-1].cpu_s[pid] - w[0].cpu_s[pid]) / (w[-1].wall - w[0].wall)

    def steady_rss_kb(self, name: str, t0: float, t1: float) -> float:
        pid = self.pid_of().get(name)
        values = [s.rss_kb[pid] for s in self.window(t0, t1) if pid in s.rss_kb]
        return float(np.median(values)) if values else float("nan")


def _proc(pid: int) -> tuple[float, int, int] | None:
    """(CPU s, VmRSS kB, VmHWM kB) of a live process, None once it is gone or a zombie."""
    try:
        _name, stat = proc_stat(pid)
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    kb = {}
    for line in status.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            kb[key] = int(value.split()[0])
    if len(kb) < 2:
        return None
    return cpu_seconds(stat), kb["VmRSS"], kb["VmHWM"]


def fly(config: Path, out: Path, *, lockstep: bool, every_s: float = 0.5, **opts) -> Flight:
    """One ``fleet sitl`` flight (bridge + one companion process per vehicle), /proc sampled
    every ``every_s`` meanwhile. Every process is stopped when this returns, also on failure
    (the harness tears down in a ``finally``)."""
    run = start_run(config, SitlOptions(out=out, lockstep=lockstep, **opts))
    flight = Flight(run)
    done = threading.Event()
    from sitl_bridge.fleet.sitl import mission_offset_s

    offset = mission_offset_s(run.config)
    truth = out / "bridge" / "states.csv"

    def sample() -> None:
        while not done.wait(every_s):
            names = flight.pid_of()
            cpu, rss, hwm = {}, {}, {}
            for name, pid in names.items():
                got = _proc(pid)
                if got is None:
                    continue
                cpu[pid], rss[pid], hwm[pid] = got
                flight.cpu_s[name] = got[0]
                if name != "bridge":
                    flight.hwm_kb[name] = got[2]
            t = _latest_time(truth) - offset
            flight.samples.append(ProcSample(time.monotonic(), t, cpu, rss, hwm))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        run_processes(run)
    finally:
        done.set()
        sampler.join(5)
    return flight


def column(header: list[str], rows: list[list[str]], name: str, mode: str | None = None):
    """One column as floats, only the rows in ``mode`` (a flight phase) when given."""
    k, m = header.index(name), header.index("mode")
    out = []
    for r in rows:
        if len(r) != len(header) or (mode is not None and r[m] != mode):
            continue
        with contextlib.suppress(ValueError):
            out.append(float(r[k]))
    return np.array(out)


def mission_rtf(header: list[str], rows: list[list[str]], duration_s: float) -> float:
    """Mission seconds per wall second over the rows with 0 <= t <= duration (flight log)."""
    t = column(header, rows, "t")
    wall = column(header, rows, "wall_time")
    keep = np.isfinite(t) & (t >= 0.0) & (t <= duration_s)
    if keep.sum() < 2:
        return float("nan")
    t, wall = t[keep], wall[keep]
    return float((t[-1] - t[0]) / (wall[-1] - wall[0]))


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f}"
