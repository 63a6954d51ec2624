"""The standalone mesh test under kernel impairment: one process per vehicle, each in its own
network namespace (sitl_bridge.impairment). Prints figures and the machine; never asserts on
time.

Run: ``.venv/bin/python -m pytest tests/bench/bench_impairment.py -q -s`` (needs root).

Scenarios: 8 vehicles × 50 Hz under 0 %, 10 %, 30 % loss (nftables on each receiver's input),
a 250 kbit/s link (tbf on each sender's mesh egress; unicast and multicast fan-out), 20 ± 10 ms
delay (the mesh's delay stage: no netem here), and 32 vehicles × 50 Hz without loss. Each
scenario is the command printed above the table with ``--out DIR``.
"""

from __future__ import annotations

import os
from pathlib import Path

from sitl_bridge.impairment.benchstats import HEADER, machine, row
from sitl_bridge.impairment.meshbench import BenchOptions, run_bench

SECONDS, WARMUP = 12.0, 2.0

SCENARIOS: list[dict] = [
    {"vehicles": 8},
    {"vehicles": 8, "loss_pct": 10.0},
    {"vehicles": 8, "loss_pct": 30.0},
    {"vehicles": 8, "kbit": 250.0},
    {"vehicles": 8, "kbit": 250.0, "multicast": True},
    {"vehicles": 8, "delay_ms": 20.0, "jitter_ms": 10.0},
    {"vehicles": 32},
]


def command(kw: dict) -> str:
    flags = {
        "vehicles": "--vehicles", "loss_pct": "--loss", "kbit": "--kbit",
        "delay_ms": "--delay-ms", "jitter_ms": "--jitter-ms",
    }  # fmt: skip
    parts = [f"{flags[k]} {v:g}" for k, v in kw.items() if k in flags]
    if kw.get("multicast"):
        parts.append("--multicast")
    return (
        "python -m sitl_bridge.impairment.meshbench --rate 50 "
        f"--seconds {SECONDS:g} --warmup {WARMUP:g} " + " ".join(parts) + " --out DIR"
    )


def test_mesh_under_impairment(tmp_path: Path) -> None:
    print(f"\nmesh in network namespaces, one process per vehicle ({machine()})")
    print(f"{SECONDS - WARMUP:g} s measured after {WARMUP:g} s warm-up per scenario")
    for kw in SCENARIOS:
        print(f"  {command(kw)}")
    print(HEADER)
    for k, kw in enumerate(SCENARIOS):
        out = tmp_path / f"s{k}"
        opts = BenchOptions(out, rate_hz=50.0, seconds=SECONDS, warmup_s=WARMUP, **kw)
        summary = run_bench(opts)
        print(f"{row(summary)}  load {os.getloadavg()[0]:.2f}", flush=True)
    print(
        "  latency: one-way, sender's wall-clock stamp to acceptance (same host, same clock);\n"
        "  loss %: 1 - received / (sent × (N-1)); cfg %: the nftables drop probability;\n"
        "  recv/s: accepted by all vehicles; nft / tbf: kernel drop counters (tbf multicast\n"
        "  drops × (N-1)); other: mesh drop reasons + socket overflow; worst: the worst\n"
        "  sender→receiver pair's delivery ratio; late: sender ticks more than a period late."
    )
