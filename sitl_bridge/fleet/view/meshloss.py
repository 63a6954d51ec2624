"""Per-neighbour mesh loss over a recent window, from the companions' cumulative counts.

Each companion's telemetry carries, per other vehicle, ``mesh.peers = {id: [received,
expected]}`` since that sender's first packet (``MeshNode.peer_counts``: accepted packets and
the sequence span seen). The loss of one link (receiver <- sender) over the last ``window_s``
seconds of the view's clock is ``1 - Δreceived / Δexpected`` between the newest count and the
one at the window's start; a link is **degraded** when that is above ``threshold`` with at
least ``min_expected`` packets expected in the window (too few packets say nothing). Counts
that go back (a restarted sender or companion) start the link's window again. A sender that
falls silent adds nothing to either count: that is the "lost" rule's business, not loss.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class LinkRules:
    """When a mesh link counts as degraded (``fleet view --mesh-loss``, ``--mesh-window``)."""

    threshold: float = 0.2
    """Loss ratio above which the link is degraded (0.2 = 20 %)."""
    window_s: float = 5.0
    """The window the loss is measured over, s of the view's wall clock."""
    min_expected: int = 20
    """Fewest packets expected within the window for a verdict."""


@dataclass(frozen=True)
class LinkLoss:
    """One link as the receiver reports it."""

    loss: float | None
    """Loss over the window (None: fewer than ``min_expected`` packets expected in it)."""
    total: float | None
    """Loss since the sender's first packet (None: nothing expected yet)."""
    expected: int
    """Packets expected within the window."""
    degraded: bool
    """``loss`` above the threshold."""

    def to_json(self) -> dict[str, Any]:
        return {
            "loss": self.loss,
            "total": self.total,
            "expected": self.expected,
            "degraded": self.degraded,
        }


class MeshLoss:
    """Every receiver's per-sender windows."""

    def __init__(self, rules: LinkRules) -> None:
        self.rules = rules
        self._history: dict[tuple[str, str], deque[tuple[float, int, int]]] = {}
        self._links: dict[str, dict[str, LinkLoss]] = {}

    def update(self, receiver: str, peers: dict[str, list[int]], now: float) -> None:
        """One telemetry message's ``mesh.peers`` of ``receiver``, arrived at ``now``."""
        out = {}
        for sender, (received, expected) in peers.items():
            out[sender] = self._link(receiver, sender, received, expected, now)
        self._links[receiver] = out

    def _link(self, rx: str, tx: str, received: int, expected: int, now: float) -> LinkLoss:
        history = self._history.setdefault((rx, tx), deque())
        if history and (received < history[-1][1] or expected < history[-1][2]):
            history.clear()  # a restart: the counts began again
        history.append((now, received, expected))
        start = now - self.rules.window_s
        while len(history) >= 2 and history[1][0] <= start:
            history.popleft()
        _, r0, e0 = history[0]
        span = expected - e0
        loss = None
        if span >= self.rules.min_expected:
            loss = min(1.0, max(0.0, 1.0 - (received - r0) / span))
        total = min(1.0, max(0.0, 1.0 - received / expected)) if expected > 0 else None
        degraded = loss is not None and loss > self.rules.threshold
        return LinkLoss(loss, total, span, degraded)

    def links(self, receiver: str) -> dict[str, LinkLoss]:
        """The receiver's links as of its newest telemetry (empty before any)."""
        return self._links.get(receiver, {})
