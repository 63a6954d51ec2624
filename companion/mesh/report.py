"""What the mesh did, at exit: the summary line and ``<log>.mesh.json`` (docs/mesh.md)."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from companion.mesh.node import MeshNode
from companion.recorder import FlightRecorder

log = logging.getLogger("companion")


def summary_line(mesh: MeshNode) -> tuple[str, dict[str, int]]:
    """One line of what the mesh received and dropped, with each neighbour's clock offset;
    and the non-zero drops per reason (a warning when any)."""
    s = mesh.stats()
    drops = {r.value: c for r, c in s.dropped.items() if c}
    line = (
        f"sent {s.sent}, received {s.datagrams} datagrams, accepted {s.accepted}, "
        f"dropped {sum(drops.values())}"
    )
    if drops:
        line += " (" + ", ".join(f"{k} {v}" for k, v in sorted(drops.items())) + ")"
    kernel = mesh.kernel_drops()
    if kernel:  # shed by the socket filter or lost to a full buffer, before any parsing
        line += f"; kernel dropped {kernel}"
    offsets = [
        f"{p.vehicle} {1e3 * p.clock_offset_s:+.1f}"
        + (" OUTSIDE WINDOW" if p.clock_outside_window else "")
        for p in s.peers
        if math.isfinite(p.clock_offset_s)
    ]
    if offsets:
        line += "; clock offsets ms: " + ", ".join(offsets)
    return line, drops


def write_mesh_stats(mesh: MeshNode, recorder: FlightRecorder) -> Path | None:
    """The mesh's counters at exit beside the step log, ``<log>.mesh.json`` (``fleet sitl``
    reports them): sent, received and dropped per reason, one-way latency of accepted packets
    (wall clock, ms) and per peer the packets accepted against the sequence span seen and its
    clock offset estimate (ms, :mod:`companion.mesh.clockoffset`)."""
    if recorder.path is None:
        return None
    s = mesh.stats()
    lat = s.latency

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    doc = {
        "vehicle": mesh.vehicle_id,
        "sent": s.sent,
        "send_errors": s.send_errors,
        "send_dropped": s.send_dropped,
        "datagrams": s.datagrams,
        "accepted": s.accepted,
        "recv_errors": s.recv_errors,
        "dropped": {r.value: c for r, c in s.dropped.items() if c},
        "latency_ms": {
            "count": lat.count,
            "min": num(lat.min_ms),
            "p50": num(lat.p50_ms),
            "p99": num(lat.p99_ms),
            "max": num(lat.max_ms),
        },
        "peers": [
            {
                "vehicle": p.vehicle,
                "received": p.received,
                "expected": p.expected,
                "loss_ratio": p.loss_ratio,
                "restarts": p.restarts,
                "clock_offset_ms": num(1e3 * p.clock_offset_s),
                "clock_outside_window": p.clock_outside_window,
            }
            for p in s.peers
        ],
    }
    path = recorder.path.with_name(recorder.path.name.removesuffix(".csv") + ".mesh.json")
    try:
        path.write_text(json.dumps(doc, indent=1) + "\n")
    except OSError as exc:  # statistics must never change the exit status
        log.warning("mesh statistics not written to %s: %s", path, exc)
        return None
    return path
