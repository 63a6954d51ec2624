"""``fleet sitl --netns``: every companion in its own network namespace, the mesh impaired.

The topology is :class:`sitl_bridge.impairment.MeshTopology` (docs/impairment.md): vehicle k's
companion runs in ``qf<run>-k``; its mesh socket is ``198.18.0.(k+1)`` on a veth to a bridge in
the hub namespace, where nftables (loss), tbf (rate) and the mesh's delay stage (delay, jitter)
act. MAVLink does **not** take that path: each namespace has its own point-to-point veth to the
root namespace, where ``sitl-bridge`` stays and binds the root end (``198.19.n.(2k+2)``) while
the companion listens on the namespace end (``udpin:198.19.n.(2k+3):<its port>``). On a drone
that link is the serial line to the flight controller, which the radio's loss and rate do not
touch; impairing it here would measure MAVLink over lossy UDP (and, in lockstep, stall the
bridge's clock), not the fleet's dependence on the mesh.

The derived fleet file (``fleet.netns.toml`` in the run directory) is what the bridge and every
companion read. The mesh refuses its built-in development key off loopback, so a fleet without
``[mesh] key``/``key_file`` gets a fresh random key for the run (``mesh.key``, mode 0600).
Teardown is in the caller's ``finally``: the companions are stopped first, then the link
counters are read and the topology closed, which kills anything left inside and removes every
namespace and root link (a crashed run's are removed by ``cleanup_leftovers`` at the next
start).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import subprocess
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.config import load_fleet_config
from sitl_bridge.impairment import Impairment, MeshTopology, cleanup_leftovers, find

if TYPE_CHECKING:
    from sitl_bridge.fleet.sitl.run import SitlRun

DERIVED_NAME = "fleet.netns.toml"
KEY_NAME = "mesh.key"


def netns_up(run: SitlRun) -> MeshTopology:
    """Build the run's namespaces and point ``run.config``/``config_path`` at the derived file.

    On any error the topology is already closed when this raises.
    """
    from sitl_bridge.toml_write import dumps

    imp: Impairment = run.options.netns  # type: ignore[assignment]
    out = run.options.out
    cleanup_leftovers()  # dead runs' only: other engineers' live topologies are untouched
    topo = MeshTopology.for_fleet(run.config, impairment=imp)
    topo.__enter__()
    try:
        source = run.config_path
        data = tomllib.loads(source.read_text())
        mesh = data.setdefault("mesh", {})
        if "key" not in mesh and "key_file" not in mesh:
            key = out / KEY_NAME
            fd = os.open(key, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_hex(32) + "\n")
            mesh["key_file"] = str(key.resolve())
        derived = topo.derive_fleet(data, source.parent)
        target = out / DERIVED_NAME
        target.write_text(
            dumps(
                derived,
                header=f"fleet sitl --netns: {source} in namespaces of run {topo.run_id}, "
                f"mesh {topo.mesh_net}, {imp}",
            )
        )
        run.config_path = target
        run.config = load_fleet_config(target)
        run.netns = {"run_id": topo.run_id, **settings(imp)}
    except BaseException:
        topo.close()
        raise
    return topo


def spawn(topo: MeshTopology | None, vehicle: str, argv: Sequence[str], **kwargs: Any):
    """A companion: in its namespace (own process group) with a topology, else as is."""
    if topo is None:
        return subprocess.Popen(argv, **kwargs)
    return topo.popen(vehicle, argv, **kwargs)


def netns_down(run: SitlRun, topo: MeshTopology) -> None:
    """Read the link counters (after the companions stopped), then remove everything."""
    stats = None
    try:
        stats = topo.link_stats()
    except Exception as exc:  # the namespaces must go regardless
        run.failures.append(f"netns: link statistics unavailable ({exc})")
    try:
        topo.close(raise_errors=True)
    except Exception as exc:
        run.failures.append(f"netns: {exc}")
    left = find(topo.run_id) if topo.run_id else {}
    if left:
        run.failures.append(f"netns: run {topo.run_id} left {left}")
    if run.netns is not None and stats is not None:
        run.netns["link"] = link_summary(stats)
        run.netns["link_per_vehicle"] = stats
    if run.netns is not None:
        run.netns["leftovers"] = bool(left)


def settings(imp: Impairment) -> dict:
    return {
        "netns": True,
        "loss_pct": imp.loss_pct,
        "kbit": imp.kbit,
        "queue_ms": imp.queue_ms if imp.kbit else None,
        "delay_ms": imp.delay_ms,
        "jitter_ms": imp.jitter_ms,
        "seed": imp.seed,
        "mechanisms": {
            "loss": "nftables numgen drop, each receiver's input hook (mesh ports)",
            "rate": "tc tbf on each sender's mesh0 egress",
            "delay": "mesh receive-path delay stage (no netem in this kernel)",
            "mavlink": "own point-to-point veth per vehicle to the root namespace, unimpaired",
        },
    }


def link_summary(stats: dict[str, dict[str, dict[str, int]]]) -> dict:
    """Fleet totals of the kernel counters: what nft dropped and passed, what tbf sent/dropped."""
    tot = {"nft_dropped": 0, "nft_passed": 0, "tbf_sent": 0, "tbf_dropped": 0}
    tot |= {"udp_rcvbuf_errors": 0, "udp_sndbuf_errors": 0}
    for s in stats.values():
        tot["nft_dropped"] += s.get("nft", {}).get("loss", 0)
        tot["nft_passed"] += s.get("nft", {}).get("pass", 0)
        tot["tbf_sent"] += s.get("tbf", {}).get("packets", 0)
        tot["tbf_dropped"] += s.get("tbf", {}).get("dropped", 0)
        tot["udp_rcvbuf_errors"] += s.get("udp", {}).get("RcvbufErrors", 0)
        tot["udp_sndbuf_errors"] += s.get("udp", {}).get("SndbufErrors", 0)
    arrived = tot["nft_dropped"] + tot["nft_passed"]
    tot["nft_loss_pct"] = 100.0 * tot["nft_dropped"] / arrived if arrived else None
    offered = tot["tbf_sent"] + tot["tbf_dropped"]
    tot["tbf_drop_pct"] = 100.0 * tot["tbf_dropped"] / offered if offered else None
    return tot


def mesh_observed(
    vehicles: Sequence[str], flight_logs: dict[str, Path], duration_s: float
) -> dict[str, Any]:
    """What the companions saw: their ``.mesh.json`` counters and the step logs' ages."""
    per: dict[str, Any] = {}
    received = expected = 0
    p50s, p99s, maxes, ages, lost_events = [], [], [], [], 0
    for vid in vehicles:
        log = flight_logs.get(vid)
        if log is None:
            continue
        entry: dict[str, Any] = {}
        mesh_json = log.with_name(log.name.removesuffix(".csv") + ".mesh.json")
        with contextlib.suppress(OSError, ValueError):
            m = json.loads(mesh_json.read_text())
            r = sum(p["received"] for p in m["peers"])
            e = sum(p["expected"] for p in m["peers"])
            received, expected = received + r, expected + e
            lat = m["latency_ms"]
            entry.update(
                sent=m["sent"],
                accepted=m["accepted"],
                gap_loss_pct=100.0 * (1.0 - r / e) if e else None,
                latency_p50_ms=lat["p50"],
                latency_p99_ms=lat["p99"],
                latency_max_ms=lat["max"],
                dropped=m.get("dropped", {}),
            )
            for lst, key in ((p50s, "p50"), (p99s, "p99"), (maxes, "max")):
                if lat[key] is not None:
                    lst.append(lat[key])
        a = _mission_ages(log, vid, vehicles, duration_s)
        if a is not None and a.size:
            ages.append(a)
            entry.update(
                age_mean_s=float(a.mean()),
                age_p99_s=float(np.percentile(a, 99)),
                age_max_s=float(a.max()),
            )
        n_lost = _lost_events(log, duration_s)
        if n_lost is not None:
            entry["mesh_lost_events"] = n_lost
            lost_events += n_lost
        per[vid] = entry
    all_ages = np.concatenate(ages) if ages else np.array([])
    return {
        "gap_loss_pct": 100.0 * (1.0 - received / expected) if expected else None,
        "latency_p50_ms": float(np.median(p50s)) if p50s else None,
        "latency_p99_ms": max(p99s) if p99s else None,
        "latency_max_ms": max(maxes) if maxes else None,
        "age_mean_s": float(all_ages.mean()) if all_ages.size else None,
        "age_p99_s": float(np.percentile(all_ages, 99)) if all_ages.size else None,
        "age_max_s": float(all_ages.max()) if all_ages.size else None,
        "mesh_lost_events": lost_events,
        "per_vehicle": per,
    }


def _mission_ages(log: Path, vid: str, vehicles: Sequence[str], duration_s: float):
    """Every finite neighbour age of ``vid``'s step log during the mission (None: unreadable)."""
    from companion.recorder import read_flight_log

    try:
        header, rows = read_flight_log(log)
        col = {name: k for k, name in enumerate(header)}
        age_cols = [col[f"age_{o}"] for o in vehicles if o != vid and f"age_{o}" in col]
        t = np.array([_num(r[col["t"]]) if len(r) == len(header) else np.nan for r in rows])
        keep = [k for k, tk in enumerate(t) if np.isfinite(tk) and 0.0 <= tk <= duration_s]
        a = np.array([[_num(rows[k][c]) for c in age_cols] for k in keep]).ravel()
    except (OSError, ValueError, KeyError):
        return None
    return a[np.isfinite(a)]


def _lost_events(log: Path, duration_s: float) -> int | None:
    """``mesh_lost`` events during the mission (before it, unheard = lost); None: no file."""
    events = log.with_name(log.name.removesuffix(".csv") + ".events.csv")
    try:
        rows = [line.split(",") for line in events.read_text().splitlines()[1:]]
    except OSError:
        return None
    return sum(
        len(r) >= 3 and r[2] == "mesh_lost" and 0.0 <= _num(r[0]) <= duration_s for r in rows
    )


def report_section(imp: dict) -> str:
    """The ``## Impairment`` section of report.md."""
    link, mesh = imp.get("link", {}), imp.get("mesh", {})

    def f(x: Any, digits: int = 2) -> str:
        if x is None or (isinstance(x, float) and not math.isfinite(x)):
            return "—"
        return f"{x:.{digits}f}" if isinstance(x, float) else str(x)

    rate = f"{imp['kbit']:g} kbit/s (tbf, queue {imp['queue_ms']:g} ms)" if imp["kbit"] else "none"
    lines = [
        "",
        "## Impairment (network namespaces)",
        "",
        f"Run `{imp.get('run_id')}`: one namespace per companion; the mesh on veths to a bridge, "
        "MAVLink on its own unimpaired veth to sitl-bridge in the root namespace.",
        "",
        "| setting | value |",
        "| --- | --- |",
        f"| loss | {imp['loss_pct']:g} % (nftables, per receiver) |",
        f"| rate | {rate} |",
        f"| delay ± jitter | {imp['delay_ms']:g} ± {imp['jitter_ms']:g} ms "
        f"(mesh delay stage, seed {imp['seed']}) |",
        "",
        "| observed | value |",
        "| --- | --- |",
        f"| nft: dropped / passed (mesh datagrams) | {link.get('nft_dropped', '—')} / "
        f"{link.get('nft_passed', '—')} ({f(link.get('nft_loss_pct'))} %) |",
        f"| tbf: sent / dropped | {link.get('tbf_sent', '—')} / {link.get('tbf_dropped', '—')} "
        f"({f(link.get('tbf_drop_pct'))} %) |",
        f"| mesh sequence-gap loss | {f(mesh.get('gap_loss_pct'))} % |",
        f"| mesh one-way latency p50 / p99 / max (wall, ms) | {f(mesh.get('latency_p50_ms'))} / "
        f"{f(mesh.get('latency_p99_ms'))} / {f(mesh.get('latency_max_ms'))} |",
        f"| neighbour state age mean / p99 / max (mission s) | {f(mesh.get('age_mean_s'), 3)} / "
        f"{f(mesh.get('age_p99_s'), 3)} / {f(mesh.get('age_max_s'), 3)} |",
        f"| mesh lost-neighbour events in the mission | {mesh.get('mesh_lost_events', '—')} |",
        f"| namespaces left after teardown | {'yes' if imp.get('leftovers') else 'none'} |",
        "",
    ]
    return "\n".join(lines)


def _num(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan
