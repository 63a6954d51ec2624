"""``sitl-bridge`` under load: stream rates and CPU in real time, the lockstep real-time factor.

Run: ``.venv/bin/python -m pytest tests/bench/bench_bridge.py -q -s``. Prints, never asserts
on time. Real time: one bridge process serving 8, 32 and 64 vehicles (ports from the OS, one
companion-side socket per vehicle that counts datagrams, two of them parsed per message type),
measured over ``BENCH_BRIDGE_SECONDS`` (default 10) after a 2 s settle; CPU from
/proc/<pid>/stat. Lockstep: 8 vehicles at the paper's 100 Hz control rate, with 8 fake lockstep
companions (pymavlink, one thread, one select loop) answering every tick with a setpoint.
"""

from __future__ import annotations

import json
import os
import select
import time
from collections import Counter
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.streams import ONBOARD_RATES_HZ
from sitl_bridge.bridge.harness import BridgeProcess
from tests.bench.machine import describe
from tests.conftest import REPO
from tests.integration.test_bridge_support import write_fleet
from tools.proc_cpu import process_cpu_s

SECONDS = float(os.environ.get("BENCH_BRIDGE_SECONDS", "10"))
FLEETS = (8, 32, 64)
NOMINAL = sum(ONBOARD_RATES_HZ.values())


def _listen(fleet, seconds: float, parsed=(0, -1)):
    clients = [fleet.client(k) for k in range(len(fleet.ids))]
    parse = {len(clients) + p if p < 0 else p for p in parsed}
    counts = [0] * len(clients)
    kinds = {k: Counter() for k in parse}
    by_fd = {c.sock.fileno(): (k, c) for k, c in enumerate(clients)}
    for c in clients:
        c.sock.setblocking(False)
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        ready, _, _ = select.select(list(by_fd), [], [], min(left, 0.1))
        for fd in ready:
            k, c = by_fd[fd]
            while True:
                try:
                    data = c.sock.recv(65535)
                except BlockingIOError:
                    break
                counts[k] += 1
                if k in kinds:
                    for m in c.mav.parse_buffer(data) or []:
                        kinds[k][m.get_type()] += 1
    for c in clients:
        c.close()
    return counts, kinds


def _realtime(tmp: Path, n: int) -> None:
    fleet = write_fleet(tmp, n=n, name=f"rt{n}.toml")
    out = tmp / f"rt{n}"
    with BridgeProcess(["--config", str(fleet.path), "--realtime", "--out", str(out)], REPO) as p:
        time.sleep(2.0)
        cpu0, wall0 = process_cpu_s(p.pid), time.monotonic()
        counts, kinds = _listen(fleet, SECONDS)
        cpu = (process_cpu_s(p.pid) - cpu0) / (time.monotonic() - wall0)
        p.stop()
    stats = json.loads((out / "bridge_stats.json").read_text())
    sent = [v["counters"].get("tx_messages", 0) for v in stats["vehicles"].values()]
    sent_rate = sum(sent) / stats["wall_time_s"] / n
    per_vehicle = [c / SECONDS for c in counts]
    rt = stats["realtime"]
    print(
        f"\nrealtime, {n} vehicles: bridge CPU {100 * cpu:.0f} % of one core; sent "
        f"{sent_rate:.0f} msg/s per vehicle (PX4 nominal {NOMINAL:.0f}), received "
        f"{min(per_vehicle):.0f}-{max(per_vehicle):.0f}; sim {stats['sim_time_s']:.1f} s in "
        f"{stats['wall_time_s']:.1f} s wall, ticks late {rt['late_ticks']}, "
        f"dropped {rt['dropped_ticks']}"
    )
    first, last = sorted(kinds)
    print(f"  {'stream':<26} {'PX4 Hz':>7} {'vehicle 1':>10} {f'vehicle {n}':>11}")
    for name, hz in sorted(ONBOARD_RATES_HZ.items(), key=lambda kv: -kv[1]):
        a, b = kinds[first][name] / SECONDS, kinds[last][name] / SECONDS
        print(f"  {name:<26} {hz:>7g} {a:>10.1f} {b:>11.1f}")


def test_realtime_stream_rates_and_cpu(tmp_path):
    print(f"\nmachine: {describe()}; window {SECONDS:g} s")
    for n in FLEETS:
        _realtime(tmp_path, n)


class _Companions:
    """Fake lockstep companions of every vehicle, served by one select loop."""

    def __init__(self, fleet) -> None:
        self.clients = [fleet.client(k, sysid=k + 1, compid=191) for k in range(len(fleet.ids))]
        self.last = [-1] * len(self.clients)
        self.answers = 0

    def run(self, proc: BridgeProcess, timeout: float = 600.0) -> None:
        for c in self.clients:
            c.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
            c.sock.setblocking(False)
        by_fd = {c.sock.fileno(): k for k, c in enumerate(self.clients)}
        nan = float("nan")
        values = (nan,) * 6 + (0.0, 0.0, 0.0, nan, nan)
        end = time.monotonic() + timeout
        while proc.proc.poll() is None and time.monotonic() < end:
            ready, _, _ = select.select(list(by_fd), [], [], 0.2)
            for fd in ready:
                k = by_fd[fd]
                c = self.clients[k]
                while True:
                    try:
                        data = c.sock.recv(65535)
                    except BlockingIOError:
                        break
                    for m in c.mav.parse_buffer(data) or []:
                        if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > self.last[k]:
                            self.last[k] = m.time_boot_ms
                            c.setpoint(k + 1, 3135, values, time_boot_ms=m.time_boot_ms)
                            self.answers += 1

    def close(self) -> None:
        for c in self.clients:
            c.close()


def test_lockstep_real_time_factor_8_vehicles(tmp_path):
    sim_s = 20.0
    fleet = write_fleet(tmp_path, n=8, rate_hz=100.0, name="ls8.toml")
    out = tmp_path / "ls"
    args = ["--config", str(fleet.path), "--lockstep", "--duration", str(sim_s), "--out", str(out)]
    companions = _Companions(fleet)
    with BridgeProcess(args, REPO) as proc:
        start = time.monotonic()
        companions.run(proc)
        wall = time.monotonic() - start
        proc.proc.wait(30)
    companions.close()
    stats = json.loads((out / "bridge_stats.json").read_text())
    waited = stats["lockstep"]["wait_wall_s"]
    print(
        f"\nlockstep, 8 vehicles, 10 ms steps: {sim_s:g} s simulated in {wall:.1f} s wall "
        f"= {sim_s / wall:.2f}x real time; {companions.answers} answers; bridge waited "
        f"{waited:.1f} s for companions; bridge CPU {stats['cpu_s']:.1f} s"
    )
    print(f"machine: {describe()}")
