"""One vehicle of the standalone mesh test: a real MeshNode in its own process and namespace.

Started by :mod:`sitl_bridge.impairment.meshbench` inside the vehicle's namespace. Binds, prints
``ready``, waits for ``start <t0>`` on stdin (so import and bind times of N processes do not eat
into the measurement), then sends its state at the rate on the shared mission clock
``time.time() - t0`` and receives everyone else's; after ``seconds`` (and a drain) it writes
its node's statistics as JSON. Ticks it fell behind on are skipped, not burst out, so measured
loss is the network's and not a catch-up flood's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import sys
import time
from pathlib import Path

from companion.config import load_fleet_config
from companion.mesh import DropReason, MeshNode, VehicleState


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="meshworker")
    p.add_argument("--config", type=Path, required=True)
    p.add_argument("--vehicle", required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--warmup", type=float, required=True)
    p.add_argument("--drain", type=float, required=True)
    p.add_argument("--out", type=Path, required=True)
    return p.parse_args(argv)


async def _run(a: argparse.Namespace) -> dict:
    config = load_fleet_config(a.config)
    n = len(config.vehicles)
    t0: list[float] = []
    clock = lambda: time.time() - t0[0] if t0 else None  # noqa: E731 (one clock for all)
    samples = int((n - 1) * a.rate * (a.seconds - a.warmup + a.drain) * 1.3) + 64
    node = MeshNode(config, a.vehicle, clock=clock, latency_samples=samples)
    me = config.vehicle(a.vehicle).index
    period = 1.0 / a.rate
    async with node:
        print("ready", flush=True)
        line = await asyncio.to_thread(sys.stdin.readline)
        word, _, value = line.partition(" ")
        if word != "start":
            raise SystemExit(f"meshworker {a.vehicle}: expected 'start <t0>', got {line!r}")
        t0.append(float(value))
        while (wait := -clock()) > 0.0:
            await asyncio.sleep(min(0.01, wait))
        tick = late = skipped = 0
        base: dict | None = None
        while (now := clock()) < a.seconds:
            if base is None and now >= a.warmup:
                node.reset_latency()
                s = node.stats()
                base = {"received": sum(p.received for p in s.peers), "sent": s.sent}
                cpu0 = time.process_time()
            if now - tick * period > period:
                behind = int(now / period) - tick
                late, skipped, tick = late + 1, skipped + behind, tick + behind
            pos = (float(me), 0.0, 1.0)
            node.send(VehicleState(tick * period, pos, (0.0, 0.0, 0.0), 0.0, 0.0), force=True)
            tick += 1
            await asyncio.sleep(max(0.0, tick * period - clock()))
        await asyncio.sleep(a.drain)
        cpu = time.process_time() - cpu0 if base is not None else float("nan")
        s = node.stats()
        lat = node.latency_samples()
    base = base or {"received": 0, "sent": 0}
    return {
        "vehicle": a.vehicle,
        "index": me,
        "measure_s": a.seconds - a.warmup,
        "sent": s.sent,
        "sent_measured": s.sent - base["sent"],
        "send_errors": s.send_errors,
        "send_dropped": s.send_dropped,
        "recv_errors": s.recv_errors,
        "datagrams": s.datagrams,
        "accepted": s.accepted,
        "received_measured": sum(p.received for p in s.peers) - base["received"],
        "dropped": {r.value: c for r, c in s.dropped.items() if c and r is not DropReason.OWN},
        "peers": [
            {"vehicle": p.vehicle, "received": p.received, "expected": p.expected} for p in s.peers
        ],
        "latency_ms": [round(float(x), 4) for x in lat],
        "late_ticks": late,
        "skipped_ticks": skipped,
        "cpu_s": cpu,
        "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    }


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    try:
        result = asyncio.run(_run(a))
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"meshworker {a.vehicle}: {exc}", file=sys.stderr)
        return 3
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
