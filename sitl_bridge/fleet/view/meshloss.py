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


@dataclass(frozen=True)
class LinkRules:
    """When a mesh link counts as degraded (``fleet view --mesh-loss``, ``--mesh-window``)."""

    threshold: float = 0.2
    """Loss ratio above which the link is degraded (0.2 = 20 %)."""
    window_s: float = 5.0
    """The window the loss is measured over, s of the view's wall clock."""
    min_expected: int = 20
    """Fewest packets expected within the window for a verdict."""


LinkLoss = list
"""One link as the snapshot carries it (compact: 32 vehicles have 992 links):
``[loss, total, expected, degraded]``: the loss over the window (None with fewer than
``min_expected`` packets expected in it), the loss since the sender's first packet (None before
any), the packets expected within the window, and whether ``loss`` is above the threshold."""


class MeshLoss:
    """Every receiver's window of counts: one entry per telemetry message (its whole
    ``mesh.peers``), so a message costs one append and a few arithmetic steps per link."""

    def __init__(self, rules: LinkRules) -> None:
        self.rules = rules
        self._history: dict[str, deque[tuple[float, dict[str, list[int]]]]] = {}
        self._links: dict[str, dict[str, LinkLoss]] = {}

    def update(self, receiver: str, peers: dict[str, list[int]], now: float) -> None:
        """One telemetry message's ``mesh.peers`` of ``receiver``, arrived at ``now``."""
        history = self._history.setdefault(receiver, deque())
        history.append((now, peers))
        if len(history) >= 2 and _went_back(history[-2][1], peers):
            history.clear()  # a restarted sender or receiver: every window begins again
            history.append((now, peers))
        start = now - self.rules.window_s
        while len(history) >= 2 and history[1][0] <= start:
            history.popleft()
        base = history[0][1]
        least, threshold = self.rules.min_expected, self.rules.threshold
        out: dict[str, LinkLoss] = {}
        for sender, (received, expected) in peers.items():
            r0, e0 = base.get(sender, (received, expected))
            span = expected - e0
            if received < r0 or span < 0:  # restarted within the window: counts began again
                r0, e0, span = received, expected, 0
            loss = None
            if span >= least:
                loss = round(min(1.0, max(0.0, 1.0 - (received - r0) / span)), 4)
            total = round(1.0 - received / expected, 4) if expected > received else 0.0
            out[sender] = [
                loss,
                total if expected else None,
                span,
                loss is not None and loss > threshold,
            ]
        self._links[receiver] = out

    def links(self, receiver: str) -> dict[str, LinkLoss]:
        """The receiver's links as of its newest telemetry (empty before any); shared, not
        copied (snapshots only serialise it)."""
        return self._links.get(receiver, {})


def _went_back(before: dict[str, list[int]], now: dict[str, list[int]]) -> bool:
    for sender, (received, expected) in now.items():
        old = before.get(sender)
        if old is not None and (received < old[0] or expected < old[1]):
            return True
    return False
