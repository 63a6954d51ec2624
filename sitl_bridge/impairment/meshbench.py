"""The standalone mesh latency test: one real process per vehicle, each in its namespace.

``python -m sitl_bridge.impairment.meshbench --vehicles 8 --rate 50 --seconds 10 --loss 10
--kbit 250 --delay-ms 20 --jitter-ms 10 --out DIR`` builds a :class:`MeshTopology`, writes
``DIR/fleet.toml`` for it, starts a :mod:`meshworker` per vehicle inside its namespace, starts
them together, and writes ``DIR/vehicles/<id>.json`` (each node's statistics) and
``DIR/meshbench.json`` (latency p50/p99/max, measured vs configured loss, packets/s, drops by
reason with the kernel's counters). Whatever happens, workers (by process group) and namespaces
are gone when it returns. Exit 0 done, 2 bad arguments, 3 a failure (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from companion.config import parse_fleet_config
from sitl_bridge.impairment.benchstats import aggregate, report
from sitl_bridge.impairment.impair import Impairment
from sitl_bridge.impairment.system import ImpairmentError
from sitl_bridge.impairment.topology import MeshTopology

BENCH_KEY = "5a" * 32
READY_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class BenchOptions:
    out: Path
    vehicles: int = 4
    rate_hz: float = 50.0
    seconds: float = 5.0
    warmup_s: float = 1.0
    loss_pct: float = 0.0
    kbit: float | None = None
    queue_ms: float = 50.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    seed: int = 0
    multicast: bool = False


def bench_fleet(n: int, rate_hz: float, multicast: bool = False) -> dict[str, Any]:
    """A valid fleet of n vehicles (n // 4 leaders, at least 1; followers hear every leader)."""
    if n < 2:
        raise ImpairmentError("the mesh test needs at least 2 vehicles")
    m = max(1, n // 4)
    lids = [f"L{k + 1}" for k in range(m)]
    vehicles = [{"id": v, "role": "leader", "initial": [float(k), 0.0, 0.0]} for k, v in
                enumerate(lids)]  # fmt: skip
    vehicles += [
        {"id": f"F{k + 1}", "role": "follower", "neighbours": lids, "initial": [k, -2.0, 0.0]}
        for k in range(n - m)
    ]
    mesh: dict[str, Any] = {"key": BENCH_KEY, "base_port": 15540, "rate_hz": rate_hz}
    if multicast:
        mesh["multicast"] = "239.255.81.70:15539"
    return {
        "fleet": {"name": f"meshbench{n}", "safety_distance_m": 0.2},
        "controller": {"rate_hz": rate_hz},
        "mesh": mesh,
        "mission": {
            "duration_s": 60.0,
            "formations": [{"name": "ring", "start_s": 0.0, "shape": "polygon", "radius_m": 2.0}],
        },
        "vehicles": vehicles,
    }


def run_bench(opts: BenchOptions) -> dict[str, Any]:
    """Run the test; returns (and writes) the meshbench.json summary."""
    out = opts.out
    (out / "vehicles").mkdir(parents=True, exist_ok=True)
    data = bench_fleet(opts.vehicles, opts.rate_hz, opts.multicast)
    config = parse_fleet_config(data)
    imp = Impairment(
        loss_pct=opts.loss_pct,
        kbit=opts.kbit,
        queue_ms=opts.queue_ms,
        delay_ms=opts.delay_ms,
        jitter_ms=opts.jitter_ms,
        seed=opts.seed,
    )
    drain = 0.2 + (opts.delay_ms + opts.jitter_ms) / 1000.0 + (imp.max_queue_delay_ms or 0) / 1e3
    with MeshTopology.for_fleet(config, impairment=imp, autopilot_link=False) as topo:
        fleet_file = topo.write_fleet_file(data, out / "fleet.toml")
        procs = {}
        for vid in config.ids:
            args = ["--config", str(fleet_file), "--vehicle", vid, "--rate", f"{opts.rate_hz}"]
            args += ["--seconds", f"{opts.seconds}", "--warmup", f"{opts.warmup_s}"]
            args += ["--drain", f"{drain}", "--out", str(out / "vehicles" / f"{vid}.json")]
            with open(out / "vehicles" / f"{vid}.log", "w") as log:
                procs[vid] = topo.popen(
                    vid,
                    [sys.executable, "-m", "sitl_bridge.impairment.meshworker", *args],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=log,
                    text=True,
                )
        _wait_ready(procs, out, READY_TIMEOUT_S + 0.5 * len(procs))
        t0 = time.time() + 0.5
        for proc in procs.values():
            proc.stdin.write(f"start {t0!r}\n")
            proc.stdin.close()
        _wait_done(procs, out, t0 + opts.seconds + drain + 30.0)
        links = topo.link_stats()
        run_id = topo.run_id
    workers = [json.loads((out / "vehicles" / f"{vid}.json").read_text()) for vid in config.ids]
    cfg = {**asdict(opts), "out": str(out), "run_id": run_id, "drain_s": drain}
    cfg.update(
        burst_bytes=imp.burst if imp.kbit else None,
        tbf_limit_bytes=imp.limit_bytes,
        max_queue_delay_ms=imp.max_queue_delay_ms,
    )
    summary = aggregate(cfg, workers, links)
    (out / "meshbench.json").write_text(json.dumps(summary, indent=2))
    return summary


def _last_line(out: Path, vid: str) -> str:
    try:
        lines = (out / "vehicles" / f"{vid}.log").read_text().strip().splitlines()
    except OSError:
        lines = []
    return lines[-1] if lines else "no output"


def _wait_ready(procs: dict[str, subprocess.Popen], out: Path, timeout_s: float) -> None:
    sel = selectors.DefaultSelector()
    for vid, proc in procs.items():
        sel.register(proc.stdout, selectors.EVENT_READ, vid)
    waiting = set(procs)
    deadline = time.monotonic() + timeout_s
    try:
        while waiting:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ImpairmentError(f"workers not ready after {timeout_s:g} s: {sorted(waiting)}")
            for key, _ in sel.select(timeout=min(left, 0.5)):
                vid = key.data
                line = procs[vid].stdout.readline()
                if line.strip() == "ready":
                    waiting.discard(vid)
                    sel.unregister(key.fileobj)
                elif not line:
                    procs[vid].wait(timeout=5)
                    raise ImpairmentError(
                        f"worker {vid} exited ({procs[vid].returncode}): {_last_line(out, vid)}"
                    )
    finally:
        sel.close()


def _wait_done(procs: dict[str, subprocess.Popen], out: Path, deadline_wall: float) -> None:
    pending = dict(procs)
    while pending:
        for vid, proc in list(pending.items()):
            code = proc.poll()
            if code is None:
                continue
            del pending[vid]
            if code != 0:
                raise ImpairmentError(f"worker {vid} failed ({code}): {_last_line(out, vid)}")
        if pending and time.time() > deadline_wall:
            raise ImpairmentError(f"workers {sorted(pending)} still running at the deadline")
        time.sleep(0.05)


def _parse(argv: list[str] | None) -> BenchOptions:
    p = argparse.ArgumentParser(
        prog="python -m sitl_bridge.impairment.meshbench",
        description="Mesh one-way latency and loss between real processes in network "
        "namespaces, under nftables loss, tbf rate limits and the mesh delay stage.",
    )
    p.add_argument("--vehicles", type=int, default=4)
    p.add_argument("--rate", type=float, default=50.0, help="send rate per vehicle, Hz")
    p.add_argument("--seconds", type=float, default=5.0, help="run length incl. warm-up")
    p.add_argument("--warmup", type=float, default=1.0, help="not measured for latency/pps")
    p.add_argument("--loss", type=float, default=0.0, help="receive loss, percent (nftables)")
    p.add_argument("--kbit", type=float, default=None, help="egress rate limit (tc tbf)")
    p.add_argument("--queue-ms", type=float, default=50.0, help="tbf queue latency")
    p.add_argument("--delay-ms", type=float, default=0.0, help="mesh delay stage mean")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="mesh delay stage jitter")
    p.add_argument("--seed", type=int, default=0, help="mesh delay stage seed")
    p.add_argument("--multicast", action="store_true", help="one multicast datagram per send")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if a.vehicles < 2 or a.rate <= 0 or a.seconds <= a.warmup or a.warmup < 0:
        p.error("need --vehicles >= 2, --rate > 0 and --seconds > --warmup >= 0")
    return BenchOptions(
        a.out, a.vehicles, a.rate, a.seconds, a.warmup, a.loss, a.kbit, a.queue_ms,
        a.delay_ms, a.jitter_ms, a.seed, a.multicast,
    )  # fmt: skip


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM tears down like Ctrl-C: the topology's __exit__ runs


def main(argv: list[str] | None = None) -> int:
    opts = _parse(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        summary = run_bench(opts)
    except (ImpairmentError, OSError, ValueError) as exc:
        print(f"meshbench: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("meshbench: interrupted; workers and namespaces removed", file=sys.stderr)
        return 130
    print(report(summary))
    print(f"wrote {opts.out / 'meshbench.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
