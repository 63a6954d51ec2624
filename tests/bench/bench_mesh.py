"""Mesh costs: codec µs per packet, one-way latency and loss at 8 and 32 vehicles × 50 Hz on
loopback, memory of a node. Prints, never asserts on time.

Run: ``.venv/bin/python -m pytest tests/bench/bench_mesh.py -q -s``.

Layout of the fleet runs: every vehicle is a real :class:`MeshNode` with its own UDP socket;
nodes are grouped into a few worker *processes* (each an asyncio loop sending all of its nodes'
states on a shared 50 Hz tick), so the figures include real kernel delivery between processes
and the cost of Python receiving every other vehicle's packets. On a real fleet each companion
is its own process receiving (N - 1) × 50 packets/s; here one process carries several nodes,
which is the harsher case for the tail latency (a packet waits while its process serves others).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from companion.config import parse_fleet_config
from companion.mesh import DropReason, MeshNode, PacketCodec, VehicleState
from tests.bench.machine import describe
from tests.fixtures.meshfleet import fleet_data, free_udp_ports

REPO = Path(__file__).resolve().parents[2]
RATE_HZ = 50.0
WARMUP_S = 2.0
MEASURE_S = 10.0


def test_codec_cost() -> None:
    codec = PacketCodec(b"k" * 32, "bench", 32)
    state = VehicleState(12.5, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), 0.5, 0.01, (0.1, 0.0, 0.2, 0.0))
    data = codec.encode(3, 1, time.time_ns(), state)
    calls = 50_000
    best_enc = best_dec = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for k in range(calls):
            codec.encode(3, k, 0, state)
        best_enc = min(best_enc, (time.perf_counter() - t0) / calls * 1e6)
        t0 = time.perf_counter()
        for _ in range(calls):
            codec.decode(data)
        best_dec = min(best_dec, (time.perf_counter() - t0) / calls * 1e6)
    bad = bytes(data[:-1]) + bytes([data[-1] ^ 1])
    t0 = time.perf_counter()
    for _ in range(calls):
        codec.decode(bad)
    bad_us = (time.perf_counter() - t0) / calls * 1e6
    print(f"\nmesh codec ({describe()}), best of 3 x {calls}, {len(data)}-byte packet")
    print(f"  encode + HMAC-SHA256 tag      {best_enc:6.2f} µs")
    print(f"  verify + decode (accepted)    {best_dec:6.2f} µs")
    print(f"  verify (bad tag, dropped)     {bad_us:6.2f} µs")


# -- fleet runs ------------------------------------------------------------------------------


def worker(spec_path: str, ids_csv: str, t0: str, out_path: str) -> None:
    """One process: run the listed nodes for WARMUP_S + MEASURE_S, write their statistics."""
    spec = json.loads(Path(spec_path).read_text())
    config = parse_fleet_config(spec["fleet"])
    ids = ids_csv.split(",")
    asyncio.run(_run_nodes(config, ids, float(t0), Path(out_path), spec["latency_samples"]))


async def _run_nodes(config, ids, t0, out_path: Path, latency_samples: int) -> None:
    clock = lambda: time.time() - t0  # noqa: E731 (shared mission clock across processes)
    period = 1.0 / RATE_HZ
    nodes = [MeshNode(config, vid, clock=clock, latency_samples=latency_samples) for vid in ids]
    async with contextlib.AsyncExitStack() as stack:  # every node closes before we report
        for node in nodes:
            await stack.enter_async_context(node)
        late = 0
        tick = 0
        while time.time() < t0:  # common start
            await asyncio.sleep(0.005)
        cpu0 = None
        received0 = None
        while True:
            now = clock()
            if cpu0 is None and now >= WARMUP_S:
                for node in nodes:
                    node.reset_latency()
                cpu0 = time.process_time()
                received0 = [sum(p.received for p in n.stats().peers) for n in nodes]
                late = 0
            if now >= WARMUP_S + MEASURE_S:
                break
            due = tick * period
            if now - due > period:
                late += 1
            for k, node in enumerate(nodes):
                node.send(VehicleState(due, (k, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0), force=True)
            tick += 1
            await asyncio.sleep(max(0.0, tick * period - clock()))
        cpu = time.process_time() - cpu0
        stats = [n.stats() for n in nodes]
        lat = np.concatenate([n.latency_samples() for n in nodes])
        result = {
            "latency_ms": lat.tolist(),
            "expected": sum(p.expected for s in stats for p in s.peers),
            "received": sum(p.received for s in stats for p in s.peers),
            "received_measured": sum(
                sum(p.received for p in s.peers) - r0
                for s, r0 in zip(stats, received0, strict=True)
            ),
            "dropped": sum(
                v for s in stats for r, v in s.dropped.items() if r is not DropReason.OWN
            ),
            "send_dropped": sum(s.send_dropped for s in stats),
            "cpu_s": cpu,
            "late_ticks": late,
            "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        }
    out_path.write_text(json.dumps(result))


def _fleet_run(tmp: Path, n: int, processes: int, multicast: bool) -> dict:
    leaders = max(2, n // 4)
    mesh: dict = {"rate_hz": RATE_HZ}
    if multicast:
        mesh["multicast"] = f"239.255.{os.getpid() % 256}.{n}:{free_udp_ports(1)[0]}"
    data = fleet_data(leaders, n - leaders, name=f"bench{n}", **mesh)
    data["controller"]["rate_hz"] = RATE_HZ
    ids = [v["id"] for v in data["vehicles"]]
    per_node = int((n - 1) * RATE_HZ * MEASURE_S * 1.2)
    spec = tmp / f"fleet{n}.json"
    spec.write_text(json.dumps({"fleet": data, "latency_samples": per_node}))
    groups = [ids[k::processes] for k in range(processes)]
    t0 = time.time() + 3.0  # time for every worker to import and bind
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = []
    outs = []
    try:
        for k, group in enumerate(groups):
            out = tmp / f"out{n}-{k}.json"
            outs.append(out)
            code = "import sys; from tests.bench.bench_mesh import worker; worker(*sys.argv[1:5])"
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", code, str(spec), ",".join(group), repr(t0), str(out)],
                    env=env,
                    cwd=REPO,
                )
            )
        for p in procs:
            p.wait(timeout=WARMUP_S + MEASURE_S + 60)
            assert p.returncode == 0, f"mesh bench worker failed ({p.returncode})"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    results = [json.loads(o.read_text()) for o in outs]
    lat = np.concatenate([np.asarray(r["latency_ms"]) for r in results])
    expected = sum(r["expected"] for r in results)
    received = sum(r["received"] for r in results)
    return {
        "n": n,
        "processes": processes,
        "mode": "multicast" if multicast else "unicast",
        "packets": int(lat.size),
        "rate_pps": sum(r["received_measured"] for r in results) / MEASURE_S,
        "p50": float(np.percentile(lat, 50)),
        "p99": float(np.percentile(lat, 99)),
        "max": float(lat.max()),
        "loss": 1.0 - received / expected if expected else 0.0,
        "dropped": sum(r["dropped"] for r in results),
        "send_dropped": sum(r["send_dropped"] for r in results),
        "cpu": [r["cpu_s"] / MEASURE_S for r in results],
        "late": sum(r["late_ticks"] for r in results),
        "rss_mb": max(r["rss_kb"] for r in results) / 1024,
    }


def test_fleet_latency_and_loss(tmp_path) -> None:
    print(f"\nmesh on loopback, {RATE_HZ:g} Hz per vehicle, {MEASURE_S:g} s after {WARMUP_S:g} s")
    print(f"machine: {describe()}")
    print(
        f"{'vehicles':>8} {'procs':>5} {'mode':>9} {'recv/s':>7} {'p50 ms':>7} {'p99 ms':>7}"
        f" {'max ms':>7} {'loss %':>7} {'drops':>6} {'late':>5} {'load':>5}  CPU per process"
    )
    for n, processes, multicast in ((8, 1, False), (8, 4, False), (32, 4, False), (32, 4, True)):
        r = _fleet_run(tmp_path, n, processes, multicast)
        cpu = " ".join(f"{c * 100:.0f}%" for c in r["cpu"])
        print(
            f"{r['n']:>8} {r['processes']:>5} {r['mode']:>9} {r['rate_pps']:>7.0f} "
            f"{r['p50']:>7.2f} {r['p99']:>7.2f} {r['max']:>7.1f} {r['loss'] * 100:>7.3f} "
            f"{r['dropped']:>6} {r['late']:>5} {os.getloadavg()[0]:>5.2f}  {cpu}"
            f"  (max RSS {r['rss_mb']:.0f} MB)"
        )
    print(
        "  recv/s: packets accepted per second, all nodes; loss: sequence gaps over the run;\n"
        "  drops: datagrams refused (stale, when a late process sends behind schedule); late:\n"
        "  sender ticks more than one period behind; load: 1-min load average after the run\n"
        "  (other work on a shared machine shows up as late ticks and tail latency)."
    )


# -- memory ----------------------------------------------------------------------------------


async def _node_memory(n: int) -> tuple[int, int]:
    config = parse_fleet_config(fleet_data(max(2, n // 4), n - max(2, n // 4), name="mem"))
    clock = lambda: 1.0  # noqa: E731
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    node = MeshNode(config, config.ids[-1], clock=clock)
    async with node:
        codec = PacketCodec(node.settings.key, config.fleet.name, n)
        idle = tracemalloc.take_snapshot()
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for seq in range(1, 20):
                for k in range(n - 1):
                    st = VehicleState(1.0, (k, 0, 0), (0, 0, 0), 0, 0)
                    s.sendto(codec.encode(k, seq, time.time_ns(), st), node.address)
                await asyncio.sleep(0.01)
        await asyncio.sleep(0.2)
        node.snapshot()
        busy = tracemalloc.take_snapshot()
    tracemalloc.stop()

    def diff(a, b) -> int:
        return sum(s.size_diff for s in b.compare_to(a, "filename"))

    return diff(before, idle), diff(before, busy)


def test_node_memory() -> None:
    print(f"\nmesh node memory (Python heap by tracemalloc; {describe()})")
    for n in (8, 32):
        idle, busy = asyncio.run(_node_memory(n))
        print(
            f"  {n:>2} vehicles: {idle / 1024:6.1f} KiB started, {busy / 1024:6.1f} KiB holding "
            "every neighbour's state (incl. the 64 KiB latency ring)"
        )
