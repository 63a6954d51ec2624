"""Aggregating the standalone mesh test: per-process JSON + kernel counters → meshbench.json."""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def machine() -> str:
    model = platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next(
                (ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), model
            )
    except OSError:
        pass
    return (
        f"{model}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}"
    )


def _pct(lat: np.ndarray, q: float) -> float:
    return float(np.percentile(lat, q)) if lat.size else math.nan


def aggregate(
    config: Mapping[str, Any],
    workers: Sequence[Mapping[str, Any]],
    links: Mapping[str, Mapping[str, Mapping[str, int]]],
) -> dict[str, Any]:
    """The run's figures; ``links`` is :meth:`MeshTopology.link_stats` taken before teardown."""
    lat = np.concatenate([np.asarray(w["latency_ms"], dtype=float) for w in workers])
    n = len(workers)
    copies = sum(w["sent"] for w in workers) * (n - 1)  # what every receiver should have got
    received = sum(p["received"] for w in workers for p in w["peers"])
    span = sum(p["expected"] for w in workers for p in w["peers"])
    sent_by = {w["vehicle"]: w["sent"] for w in workers}
    pair = [p["received"] / max(1, sent_by[p["vehicle"]]) for w in workers for p in w["peers"]]
    measure_s = float(config["seconds"]) - float(config["warmup_s"])
    p = float(config["loss_pct"]) / 100.0
    sigma = math.sqrt(p * (1.0 - p) / copies) if copies else math.nan
    drops = _drops(config, workers, links, copies - received)
    pps = sum(w["received_measured"] for w in workers) / measure_s
    cpu = [w["cpu_s"] / measure_s for w in workers]
    return {
        "config": dict(config),
        "machine": machine(),
        "load_avg_1min": os.getloadavg()[0],
        "latency_ms": _latency(lat),
        "loss": {
            "configured": p,
            "measured": 1.0 - received / copies if copies else math.nan,
            "copies_sent": copies,
            "received": received,
            "sigma": sigma,
            "sequence_gap": 1.0 - received / span if span else math.nan,
            "pair_delivery_min": min(pair) if pair else math.nan,
            "pairs_below_half": sum(1 for d in pair if d < 0.5),
        },
        "packets_per_s": pps,
        "packets_per_s_per_vehicle": pps / len(workers),
        "sent_per_s": sum(w["sent_measured"] for w in workers) / measure_s,
        "drops": drops,
        "late_ticks": sum(w["late_ticks"] for w in workers),
        "skipped_ticks": sum(w["skipped_ticks"] for w in workers),
        "cpu_per_process": {"mean": float(np.mean(cpu)), "max": float(np.max(cpu))},
        "rss_mb_max": max(w["rss_kb"] for w in workers) / 1024.0,
        "links": {k: dict(v) for k, v in links.items()},
        "vehicles": {w["vehicle"]: _vehicle(w) for w in workers},
    }


def _latency(lat: np.ndarray) -> dict[str, float]:
    return {
        "count": int(lat.size),
        "min": float(lat.min()) if lat.size else math.nan,
        "p50": _pct(lat, 50),
        "p99": _pct(lat, 99),
        "max": float(lat.max()) if lat.size else math.nan,
        "mean": float(lat.mean()) if lat.size else math.nan,
    }


def _vehicle(w: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "received": sum(p["received"] for p in w["peers"]),
        "sequence_span": sum(p["expected"] for p in w["peers"]),
        "silent_peers": [p["vehicle"] for p in w["peers"] if p["received"] == 0],
        "p50_ms": _pct(np.asarray(w["latency_ms"], dtype=float), 50),
        "late_ticks": w["late_ticks"],
    }


def _drops(
    config: Mapping[str, Any],
    workers: Sequence[Mapping[str, Any]],
    links: Mapping[str, Mapping[str, Mapping[str, int]]],
    missing: int,
) -> dict[str, int]:
    """Where the ``missing`` copies went, by mechanism; what none explains is ``unexplained``."""
    n = len(workers)
    mesh_drops: dict[str, int] = {}
    for w in workers:
        for reason, count in w["dropped"].items():
            mesh_drops[reason] = mesh_drops.get(reason, 0) + count
    nft_loss = sum(v["nft"].get("loss", 0) for v in links.values())
    fanout = n - 1 if config.get("multicast") else 1  # a multicast datagram feeds n - 1
    tbf_drop = sum(v["tbf"].get("dropped", 0) for v in links.values()) * fanout
    drops = {
        "nft_loss": nft_loss,
        "tbf_tail_drop": tbf_drop,
        "udp_rcvbuf": sum(v.get("udp", {}).get("RcvbufErrors", 0) for v in links.values()),
        "send_buffer_full": sum(w["send_dropped"] for w in workers),
        "send_errors": sum(w["send_errors"] for w in workers),
        **{f"mesh_{k}": v for k, v in sorted(mesh_drops.items())},
    }
    drops["unexplained"] = missing - sum(v for k, v in drops.items() if k != "send_errors")
    return drops


def describe_config(c: Mapping[str, Any]) -> str:
    parts = [f"{c['vehicles']} × {c['rate_hz']:g} Hz"]
    if c.get("loss_pct"):
        parts.append(f"{c['loss_pct']:g} % loss")
    if c.get("kbit"):
        parts.append(f"{c['kbit']:g} kbit/s")
    if c.get("delay_ms"):
        parts.append(f"{c['delay_ms']:g} ± {c['jitter_ms']:g} ms")
    if c.get("multicast"):
        parts.append("multicast")
    return ", ".join(parts)


HEADER = (
    f"{'scenario':<34} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'loss %':>7} {'cfg %':>6}"
    f" {'recv/s':>7} {'nft':>6} {'tbf':>6} {'other':>6} {'worst':>6} {'late':>5}"
)


def row(s: Mapping[str, Any]) -> str:
    lat, loss, d = s["latency_ms"], s["loss"], s["drops"]
    other = sum(v for k, v in d.items() if k not in ("nft_loss", "tbf_tail_drop", "unexplained"))
    return (
        f"{describe_config(s['config']):<34} {lat['p50']:>7.2f} {lat['p99']:>7.2f} "
        f"{lat['max']:>7.1f} {loss['measured'] * 100:>7.2f} {loss['configured'] * 100:>6.1f} "
        f"{s['packets_per_s']:>7.0f} {d['nft_loss']:>6} {d['tbf_tail_drop']:>6} {other:>6} "
        f"{loss['pair_delivery_min'] * 100:>5.0f}% {s['late_ticks']:>5}"
    )


def report(s: Mapping[str, Any]) -> str:
    c, lat, loss = s["config"], s["latency_ms"], s["loss"]
    drops = ", ".join(f"{k} {v}" for k, v in s["drops"].items() if v) or "none"
    return "\n".join(
        [
            f"meshbench: {describe_config(c)}; {c['seconds'] - c['warmup_s']:g} s measured "
            f"after {c['warmup_s']:g} s warm-up",
            f"machine: {s['machine']} (load {s['load_avg_1min']:.2f})",
            f"one-way latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, max "
            f"{lat['max']:.1f} ms, min {lat['min']:.2f} ms ({lat['count']} packets)",
            f"loss: measured {loss['measured'] * 100:.2f} % vs configured "
            f"{loss['configured'] * 100:g} % (binomial σ {loss['sigma'] * 100:.2f} %, "
            f"{loss['received']}/{loss['copies_sent']} copies received; the mesh's own "
            f"sequence-gap figure {loss['sequence_gap'] * 100:.2f} %, "
            f"{loss['pairs_below_half']} sender→receiver pairs got < 50 %, worst "
            f"{loss['pair_delivery_min'] * 100:.0f} %)",
            f"packets/s: {s['packets_per_s']:.0f} received by all ("
            f"{s['packets_per_s_per_vehicle']:.0f} per vehicle), {s['sent_per_s']:.0f} sent",
            f"drops: {drops}",
            f"sender: {s['late_ticks']} late ticks, {s['skipped_ticks']} skipped; CPU per "
            f"process mean {s['cpu_per_process']['mean'] * 100:.0f} %, max "
            f"{s['cpu_per_process']['max'] * 100:.0f} %",
        ]
    )
