"""How much mesh traffic one companion verifies: a budget, with hostile-looking traffic shed first.

Verifying a datagram (size, header, HMAC, replay window, clock) costs CPU the control loop needs;
a flood of 100k datagrams in 13 s raised the loop's tick from 3.2 to 4.4 ms on a loaded box and
starved its other input (issue 15). So the receive path verifies at most ``rate`` datagrams per
second (a token bucket of ``burst``), several times what the fleet sends. Datagrams from an
address that is not a fleet vehicle's are verified only while more than half the bucket is left;
those from a vehicle's address until it is empty. What is not verified is read off the socket and
counted (``shed``), so the kernel queue never fills with junk ahead of genuine packets.
Source addresses are a cheap priority, never a check: every packet verified is still verified.
"""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterable

HEADROOM = 8.0
"""Budget as a multiple of what the fleet's vehicles send this node."""
MIN_RATE_HZ = 500.0
"""Budget floor, datagrams/s (small fleets, tests that send bursts of bad packets)."""
BURST_S = 0.25
"""Bucket depth as seconds of budget (a companion descheduled for 0.1 s reads a burst)."""
MIN_BURST = 50.0
"""Bucket depth floor, datagrams."""


def _resolved(host: str) -> set[str]:
    out = {host}
    with contextlib.suppress(OSError):
        out.add(socket.gethostbyname(host))
    return out


class Intake:
    """The admission decision for each received datagram (see module docstring)."""

    def __init__(
        self, peers: Iterable[tuple[str, int]], by_host: bool, rate_hz: float, burst: float
    ) -> None:
        """``peers``: the vehicles' mesh addresses; ``by_host``: match on the host only
        (multicast, where every vehicle sends from the group's port)."""
        self.by_host = by_host
        self.known: set[tuple[str, int]] = set()
        self.hosts: set[str] = set()
        for host, port in peers:
            for h in _resolved(host):
                self.known.add((h, port))
                self.hosts.add(h)
        self.rate_hz = rate_hz
        self.burst = burst
        self._tokens = burst
        self._at: float | None = None
        self.shed_unknown = 0
        """Datagrams from non-fleet addresses read and dropped unverified."""
        self.shed_budget = 0
        """Datagrams from fleet addresses dropped unverified (budget spent)."""

    @classmethod
    def for_fleet(
        cls, peers: list[tuple[str, int]], multicast: bool, mesh_rate_hz: float
    ) -> Intake:
        rate = max(MIN_RATE_HZ, HEADROOM * mesh_rate_hz * max(1, len(peers)))
        return cls(peers, multicast, rate, max(MIN_BURST, BURST_S * rate))

    def _known(self, addr) -> bool:
        if self.by_host:
            return addr[0] in self.hosts
        return (addr[0], addr[1]) in self.known

    def admit(self, addr, now: float) -> bool:
        """True: verify this datagram; False: drop it unverified (counted)."""
        if self._at is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_hz)
        self._at = now
        known = self._known(addr)
        floor = 1.0 if known else 0.5 * self.burst
        if self._tokens >= floor:
            self._tokens -= 1.0
            return True
        if known:
            self.shed_budget += 1
        else:
            self.shed_unknown += 1
        return False

    def counters(self) -> dict[str, int]:
        return {"unknown": self.shed_unknown, "budget": self.shed_budget}
