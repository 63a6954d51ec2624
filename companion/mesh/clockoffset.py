"""How far each neighbour's clock is from ours, from the packets it sends.

Every packet carries the sender's wall clock at encoding (``wall_ns``). For a packet received at
our wall time ``r``, ``r - wall_ns = offset + delay``, where ``offset`` is our clock minus the
sender's and ``delay`` the one-way transit. Transit is never negative and its smallest values are
close to the link's floor, so the smallest ``r - wall_ns`` over a recent window estimates the
offset (plus that floor, a fraction of a millisecond on a mesh). A window rather than the
all-time minimum follows a clock that is being stepped or slewed by NTP/chrony. Stamps are only
trusted after the packet's tag has been verified (a forger cannot pull the estimate).

The freshness window judges ``now - stamp = offset + delay``: a neighbour whose offset is above
``stale_after_s`` or below ``-future_tolerance_s`` has every packet dropped, so the node warns
as soon as the estimate leaves that window (docs/mesh.md, "Clock offsets").
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

BUCKET_NS = 1_000_000_000
"""Minima are kept per second of receive time."""


@dataclass(frozen=True)
class OffsetEstimate:
    """One neighbour's clock as this node sees it."""

    offset_s: float
    """Our clock minus the sender's plus the link's delay floor, s (NaN before any packet)."""
    samples: int
    """Packets that went into the estimate since the node started."""


class OffsetEstimator:
    """Sliding-window minimum of ``receive - send`` (``window_s`` of receive time)."""

    def __init__(self, window_s: float = 10.0) -> None:
        self._buckets: deque[tuple[int, int]] = deque()  # (bucket index, min diff ns)
        self._window = max(1, math.ceil(window_s * 1e9 / BUCKET_NS))
        self.samples = 0

    def add(self, received_ns: int, sent_ns: int) -> None:
        diff = received_ns - sent_ns
        bucket = received_ns // BUCKET_NS
        b = self._buckets
        if b and b[-1][0] == bucket:
            if diff < b[-1][1]:
                b[-1] = (bucket, diff)
        elif not b or bucket > b[-1][0]:
            b.append((bucket, diff))
        else:  # our clock stepped back: start over rather than mix two time bases
            b.clear()
            b.append((bucket, diff))
        while b and b[0][0] <= bucket - self._window:
            b.popleft()
        self.samples += 1

    @property
    def offset_s(self) -> float:
        if not self._buckets:
            return math.nan
        return min(d for _, d in self._buckets) * 1e-9

    def estimate(self) -> OffsetEstimate:
        return OffsetEstimate(self.offset_s, self.samples)


def outside_window(offset_s: float, stale_after_s: float, future_tolerance_s: float) -> bool:
    """True when an offset alone puts a neighbour's packets outside the freshness window."""
    return math.isfinite(offset_s) and not -future_tolerance_s <= offset_s <= stale_after_s
