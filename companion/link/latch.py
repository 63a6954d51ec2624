"""Which autopilot this link talks to: latched from its first valid HEARTBEAT, kept until silence.

Anyone on the network can send a datagram to the companion's port. The link therefore takes
its peer from the first message that proves to be an autopilot (parsed by pymavlink, signed
when signing is on, a HEARTBEAT of the configured system id with ``autopilot`` set), and from
then on admits only that address, system id and component id, and sends only there. It is
open to a new peer again only once the latched one has been silent for ``timeout_s``.

Everything refused is counted by reason in :class:`LinkCounters` (``dropped``). Datagrams from
another address are refused by the transport before they are parsed, so a flood costs one
comparison per datagram and never takes the autopilot's place in the receive queue.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("companion.link")

FOREIGN_REASONS = ("foreign_address", "foreign_system", "foreign_component")


@dataclass
class LinkCounters:
    """What the link received, sent and dropped (by reason); in telemetry and on shutdown."""

    received: int = 0
    """Messages admitted from the latched autopilot."""
    sent: int = 0
    queue_dropped: int = 0
    """Chunks the receive queue discarded because the reader fell behind."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Refused input by reason: ``bad_data``, ``unknown_message``, ``bad_signature``,
    ``unsigned``, ``unlatched``
    (before any autopilot was latched), ``foreign_address``/``_system``/``_component``,
    ``time_forward``, ``time_backward``, ``reordered`` (see docs/companion.md)."""
    latches: int = 0
    """Times an autopilot was latched (1 in a normal run; more after silences)."""
    reboots: int = 0
    """Autopilot clock restarts accepted (a reboot, or a clock that stayed unusable)."""
    resyncs: int = 0
    """Jumps ahead of the autopilot clock confirmed by the messages after them."""
    by_type: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    @property
    def bad_data(self) -> int:
        return self.dropped.get("bad_data", 0)

    @property
    def bad_signature(self) -> int:
        return self.dropped.get("bad_signature", 0) + self.dropped.get("unsigned", 0)

    @property
    def foreign(self) -> int:
        """Well-formed input from anything but the latched autopilot."""
        return sum(self.dropped.get(r, 0) for r in FOREIGN_REASONS)

    def summary(self) -> dict:
        return {
            "received": self.received,
            "sent": self.sent,
            "queue_dropped": self.queue_dropped,
            "latches": self.latches,
            "reboots": self.reboots,
            "resyncs": self.resyncs,
            "dropped": dict(sorted(self.dropped.items())),
        }


@dataclass(frozen=True)
class Peer:
    """The latched autopilot."""

    address: tuple[str, int] | None
    """UDP (host, port) it sends from; None on a serial link."""
    system: int
    component: int


DEFAULT_LINK_TIMEOUT_S = 5.0
"""Autopilot silence after which the link may latch another address (``[link] link_timeout_s``)."""


class AutopilotLatch:
    """The latch rule, shared by the transport (addresses) and the connection (messages)."""

    def __init__(
        self,
        system_id: int,
        counters: LinkCounters,
        timeout_s: float = DEFAULT_LINK_TIMEOUT_S,
        require_signed: bool = False,
    ) -> None:
        self.system_id = system_id
        self.counters = counters
        self.timeout_s = timeout_s
        self.require_signed = require_signed
        self.peer: Peer | None = None
        self.heard_at = -math.inf
        """``time.monotonic()`` of the last message admitted from the peer."""

    def silent(self, now: float) -> bool:
        """True when no peer is latched or it has been silent for ``timeout_s``."""
        return self.peer is None or now - self.heard_at >= self.timeout_s

    def admits_address(self, address: tuple[str, int], now: float | None = None) -> bool:
        """Transport check before parsing: only the peer's address, unless it fell silent."""
        peer = self.peer
        if peer is None or address == peer.address:
            return True
        if self.silent(time.monotonic() if now is None else now):
            return True
        self.counters.drop("foreign_address")
        return False

    def admit(self, msg, address: tuple[str, int] | None, now: float) -> bool:
        """Whether a parsed message is from the latched autopilot (latching it if due)."""
        if msg.get_srcSystem() != self.system_id:
            return self._refuse("foreign_system")
        if self.require_signed and not getattr(msg, "_signed", False):
            return self._refuse("unsigned")
        peer = self.peer
        if peer is not None and address == peer.address:
            if msg.get_srcComponent() != peer.component:
                return self._refuse("foreign_component")
            self.heard_at = now
            return True
        if self.silent(now) and _is_autopilot_heartbeat(msg):
            self._latch(Peer(address, msg.get_srcSystem(), msg.get_srcComponent()), now)
            return True
        return self._refuse("unlatched" if peer is None else "foreign_address")

    def _latch(self, peer: Peer, now: float) -> None:
        previous, silence = self.peer, now - self.heard_at
        self.peer, self.heard_at = peer, now
        self.counters.latches += 1
        where = "serial" if peer.address is None else f"{peer.address[0]}:{peer.address[1]}"
        if previous is None:
            log.info("latched autopilot %d/%d at %s", peer.system, peer.component, where)
        else:
            log.warning(
                "re-latched autopilot %d/%d at %s after %.1f s of silence",
                peer.system,
                peer.component,
                where,
                silence,
            )

    def _refuse(self, reason: str) -> bool:
        self.counters.drop(reason)
        return False


def _is_autopilot_heartbeat(msg) -> bool:
    return msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
