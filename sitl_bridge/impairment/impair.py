"""Which kernel mechanism provides which impairment, and the commands that set them up.

- **Loss**: nftables on each *receiver's* input hook, ``numgen random mod 10000 < 100·P drop``
  on the mesh UDP ports only (0.01 % resolution). The sender sees nothing, as with radio loss,
  and every receiver loses independently. A second rule counts what passes.
- **Bandwidth**: ``tc qdisc tbf`` as the root qdisc of each vehicle's mesh interface (egress):
  rate R, bucket ``burst`` (default max(1600 B, 20 ms of R): one full Ethernet frame must fit
  or tbf would never send it), queue ``latency`` (default 50 ms, so ``limit`` = R·latency +
  burst bytes). Beyond the rate packets queue (delay grows up to limit/R), then tail-drop,
  silently (UDP counts the qdisc drop in SndbufErrors, the socket sees no error). tbf counts
  whole frames: a 100-byte mesh packet is 142 bytes (UDP 8 + IPv4 20 + Ethernet 14).
- **Delay and jitter**: not the kernel's. This kernel has no netem ("qdisc kind is unknown"), so
  they come from the mesh's own seeded receive-path delay stage, ``[mesh] delay_ms``,
  ``jitter_ms``, ``seed`` (companion/mesh/delay.py), which the derived fleet file sets.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass

from sitl_bridge.impairment.system import ImpairmentError

NFT_TABLE = "qfimpair"
MESH_IF = "mesh0"
ETH_OVERHEAD = 14
MIN_BURST = 1600


@dataclass(frozen=True)
class Impairment:
    """What one vehicle's mesh link suffers (defaults: nothing)."""

    loss_pct: float = 0.0
    """Random loss on reception, percent (nftables, receiver's input hook)."""
    kbit: float | None = None
    """Egress rate limit of each vehicle's mesh interface, kbit/s (tc tbf); None = none."""
    burst_bytes: int | None = None
    """tbf bucket; None = max(1600 B, 20 ms at the rate)."""
    queue_ms: float = 50.0
    """tbf ``latency``: how long a packet may wait for tokens before tail drop."""
    delay_ms: float = 0.0
    """Mean added delay, ms: the mesh delay stage (user space; no netem here)."""
    jitter_ms: float = 0.0
    """Delay stage jitter: each datagram waits delay_ms ± U(jitter_ms)."""
    seed: int = 0
    """Delay stage seed (the mesh adds the vehicle index)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_pct <= 100.0:
            raise ImpairmentError(f"loss must be 0-100 %, got {self.loss_pct:g}")
        if self.kbit is not None and not self.kbit >= 8.0:
            raise ImpairmentError(f"rate must be at least 8 kbit/s, got {self.kbit:g}")
        if self.burst_bytes is not None and self.burst_bytes < MIN_BURST:
            raise ImpairmentError(f"burst must be at least {MIN_BURST} bytes (one frame)")
        if not self.queue_ms > 0.0:
            raise ImpairmentError(f"queue latency must be positive, got {self.queue_ms:g} ms")
        if self.delay_ms < 0.0 or not 0.0 <= self.jitter_ms <= self.delay_ms:
            raise ImpairmentError("need delay_ms >= 0 and 0 <= jitter_ms <= delay_ms")

    @property
    def burst(self) -> int:
        if self.burst_bytes is not None:
            return self.burst_bytes
        return max(MIN_BURST, int(self.kbit * 1000 / 8 * 0.020)) if self.kbit else MIN_BURST

    @property
    def limit_bytes(self) -> int | None:
        """Bytes tbf queues before tail drop (what tc derives from ``latency``)."""
        if self.kbit is None:
            return None
        return int(self.kbit * 1000 / 8 * self.queue_ms / 1000) + self.burst

    @property
    def max_queue_delay_ms(self) -> float | None:
        """Longest wait in a full tbf queue: limit / rate."""
        if self.kbit is None:
            return None
        return self.limit_bytes * 8 / self.kbit


def nft_ruleset(impairment: Impairment, ports: Iterable[int]) -> str:
    """The receiver's table (replaces any earlier one atomically: one nft transaction)."""
    ports = sorted(set(ports))
    match = f'iifname "{MESH_IF}" meta l4proto udp'
    if ports:
        match += " udp dport { " + ", ".join(str(p) for p in ports) + " }"
    threshold = round(impairment.loss_pct * 100)
    rules = []
    if threshold > 0:
        rules.append(f'{match} numgen random mod 10000 < {threshold} counter drop comment "loss"')
    rules.append(f'{match} counter comment "pass"')
    body = "\n".join(f"    {r}" for r in rules)
    return (
        f"table inet {NFT_TABLE}\n"
        f"delete table inet {NFT_TABLE}\n"
        f"table inet {NFT_TABLE} {{\n"
        "  chain input {\n"
        "    type filter hook input priority -10; policy accept;\n"
        f"{body}\n"
        "  }\n"
        "}\n"
    )


def tbf_args(impairment: Impairment) -> list[str] | None:
    """``tc qdisc replace`` arguments for the egress limit, None when unlimited."""
    if impairment.kbit is None:
        return None
    return [
        "qdisc", "replace", "dev", MESH_IF, "root", "tbf",
        "rate", f"{impairment.kbit:g}kbit",
        "burst", str(impairment.burst),
        "latency", f"{impairment.queue_ms:g}ms",
    ]  # fmt: skip


def nft_counters(text: str) -> dict[str, int]:
    """``nft -j list table`` → {"loss": packets dropped, "pass": packets let through}."""
    out = {"loss": 0, "pass": 0}
    for item in json.loads(text or "{}").get("nftables", []):
        rule = item.get("rule")
        if not rule or rule.get("comment") not in out:
            continue
        for expr in rule.get("expr", []):
            if "counter" in expr:
                out[rule["comment"]] = int(expr["counter"]["packets"])
    return out


def tbf_counters(text: str) -> dict[str, int]:
    """``tc -s -j qdisc show dev mesh0`` → sent packets/bytes, drops, overlimits, backlog."""
    for q in json.loads(text or "[]"):
        if q.get("kind") == "tbf":
            return {
                "packets": int(q.get("packets", 0)),
                "bytes": int(q.get("bytes", 0)),
                "dropped": int(q.get("drops", 0)),
                "overlimits": int(q.get("overlimits", 0)),
                "backlog_bytes": int(q.get("backlog", 0)),
            }
    return {}


def udp_counters(snmp: str) -> dict[str, int]:
    """The ``Udp:`` rows of ``/proc/net/snmp`` as a dict."""
    rows = [ln.split()[1:] for ln in snmp.splitlines() if ln.startswith("Udp:")]
    if len(rows) < 2:
        return {}
    return {k: int(v) for k, v in zip(rows[0], rows[1], strict=False)}
