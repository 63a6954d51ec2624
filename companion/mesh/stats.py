"""The mesh node's counters and its ring of one-way latencies, and the statistics built from them.

Counters and latencies are for reports and telemetry only; nothing here decides control.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from companion.mesh.neighbours import Neighbour, NeighbourStatus
from companion.mesh.packet import DropReason


@dataclass(frozen=True)
class LatencyStats:
    """One-way latency from the sender's wall-clock stamp to acceptance (the ring's packets)."""

    count: int
    """Samples in the window."""
    min_ms: float
    """Smallest, ms (NaN without samples)."""
    p50_ms: float
    """Median, ms."""
    p99_ms: float
    """99th percentile, ms."""
    max_ms: float
    """Largest, ms."""


@dataclass(frozen=True)
class PeerStats:
    """One other vehicle as seen by this node."""

    vehicle: str
    """Vehicle id."""
    status: NeighbourStatus
    """Current status."""
    received: int
    """Packets accepted since its first (or its restart)."""
    expected: int
    """Sequence span seen: highest - first + 1."""
    loss_ratio: float
    """1 - received / expected (0 with nothing expected)."""
    restarts: int
    """Times its sequence went back (a restarted companion) and the window was reset."""
    age_s: float
    """Age of its latest state, s."""
    clock_offset_s: float = math.nan
    """Our clock minus its clock plus the link's delay floor (:mod:`.clockoffset`), s."""
    clock_outside_window: bool = False
    """That offset alone puts its packets outside the freshness window (warned once)."""


@dataclass(frozen=True)
class MeshStats:
    """Counters since the node started."""

    sent: int
    """Packets encoded and handed to the socket (one per send, whatever the fan-out)."""
    send_errors: int
    """Socket errors reported on sending, and states that could not be encoded."""
    send_dropped: int
    """Datagram copies dropped because the socket's send buffer was full (never queued)."""
    datagrams: int
    """Datagrams received (before verification)."""
    accepted: int
    """Datagrams accepted."""
    dropped: Mapping[DropReason, int]
    """Datagrams dropped, per reason."""
    latency: LatencyStats
    """One-way latency of accepted packets."""
    peers: tuple[PeerStats, ...]
    """Every other vehicle, fleet order."""
    events_dropped: int
    """Events lost because nobody drained the event queue."""
    recv_errors: int = 0
    """Socket errors reported while receiving (queued ICMP errors and the like)."""


class Counters:
    """What the node counts, and the latency ring (``samples`` one-way latencies, ms)."""

    def __init__(self, samples: int) -> None:
        self.sent = self.send_errors = self.send_dropped = 0
        self.datagrams = self.accepted = self.events_dropped = self.recv_errors = 0
        self.dropped = dict.fromkeys(DropReason, 0)
        self._ring = np.full(max(1, samples), np.nan)
        self._n = 0

    def latency(self, ms: float) -> None:
        self._ring[self._n % len(self._ring)] = ms
        self._n += 1

    def latency_samples(self) -> np.ndarray:
        """The latencies kept (ms, oldest first once the ring has wrapped); a copy."""
        ring, n = self._ring, self._n
        if n <= len(ring):
            return ring[:n].copy()
        k = n % len(ring)
        return np.concatenate([ring[k:], ring[:k]])

    def reset_latency(self) -> None:
        self._ring[:] = np.nan
        self._n = 0

    def latency_stats(self) -> LatencyStats:
        filled = self.latency_samples()
        if not filled.size:
            return LatencyStats(0, math.nan, math.nan, math.nan, math.nan)
        p50, p99 = np.percentile(filled, [50.0, 99.0])
        return LatencyStats(
            int(filled.size), float(filled.min()), float(p50), float(p99), float(filled.max())
        )

    def stats(self, peers: tuple[PeerStats, ...]) -> MeshStats:
        return MeshStats(
            self.sent,
            self.send_errors,
            self.send_dropped,
            self.datagrams,
            self.accepted,
            dict(self.dropped),
            self.latency_stats(),
            peers,
            self.events_dropped,
            self.recv_errors,
        )


def peer_stats(peer: Neighbour, age_s: float) -> PeerStats:
    """``age_s``: the age of its latest state (inf if never heard)."""
    top = peer.window.top
    expected = 0 if top is None else top - peer.first_seq + 1
    return PeerStats(
        peer.id,
        peer.status,
        peer.received,
        expected,
        1.0 - peer.received / expected if expected else 0.0,
        peer.restarts,
        age_s,
        peer.clock.offset_s,
        peer.clock_warned,
    )
