"""One emulated MAVLink UDP endpoint: framing by pymavlink, datagrams by asyncio.

A link binds one UDP port and sends to its configured peer plus whoever sent it valid MAVLink
(PX4 answers a UDP partner where it came from, which is how MAVSDK on ``udpin://0.0.0.0:14540``
works). Each datagram is parsed on its own: a truncated or corrupt frame is counted and dropped
without eating the next datagram's bytes. Nothing here knows what the messages mean.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.counters import Counters

Address = tuple[str, int]

PEER_TIMEOUT_S = 30.0
"""A learned peer that stays silent this long (wall clock) is no longer sent to."""
MAX_LEARNED_PEERS = 4
"""At most this many learned peers per link (the oldest is dropped)."""


class Link(asyncio.DatagramProtocol):
    """A pymavlink-framed UDP endpoint for one vehicle (sysid, compid 1)."""

    def __init__(
        self,
        name: str,
        sysid: int,
        peer: Address | None,
        on_message: Callable[[object, Link, Address], None],
        counters: Counters,
    ) -> None:
        self.name = name
        self.peer = peer
        self._on_message = on_message
        self._counters = counters
        self._transport: asyncio.DatagramTransport | None = None
        self._learned: dict[Address, float] = {}
        self._targets: tuple[Address, ...] = (peer,) if peer else ()
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.sent = 0
        """Messages sent (a plain int: this is the hot path; see the vehicle's counters)."""

    # -- asyncio protocol -----------------------------------------------------------------

    def connection_made(self, transport) -> None:
        self._transport = transport

    def connection_lost(self, exc) -> None:
        self._transport = None

    def error_received(self, exc) -> None:
        self._counters.inc("tx_error")

    def datagram_received(self, data: bytes, addr) -> None:
        self._counters.inc("rx_datagrams")
        addr = (addr[0], addr[1])
        for msg in self.decode(data):
            self._learn(addr)
            try:
                self._on_message(msg, self, addr)
            except Exception:  # one vehicle's bad input must never stop the bridge
                self._counters.inc("rx_handler_error")

    # -- framing --------------------------------------------------------------------------

    def decode(self, data: bytes) -> list:
        """Valid messages of one datagram; every failure counted by kind."""
        signing = self.mav.signing
        bad_sig, refused = signing.badsig_count, signing.reject_count
        try:
            parsed = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on a few malformed headers even when robust
            parsed = []
            self._counters.inc("rx_bad_frame")
        out = []
        for msg in parsed:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    continue  # counted below from pymavlink's own signature tallies
                self._counters.inc("rx_bad_frame")
            elif kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                self._counters.inc("rx_unknown_message")
            else:
                out.append(msg)
        if signing.badsig_count != bad_sig:
            self._counters.inc("rx_bad_signature", signing.badsig_count - bad_sig)
        if signing.reject_count != refused:
            self._counters.inc("rx_unsigned_refused", signing.reject_count - refused)
        if self.mav.buf_len() > 0:
            self._counters.inc("rx_truncated")
            self._discard_partial()
        if out:
            self._counters.inc("rx_messages", len(out))
        return out

    def _discard_partial(self) -> None:
        """Forget a frame cut short by the end of its datagram (UDP keeps frames whole)."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    # -- sending --------------------------------------------------------------------------

    def _learn(self, addr: Address) -> None:
        now = time.monotonic()
        if addr != self.peer and addr not in self._learned:
            if len(self._learned) >= MAX_LEARNED_PEERS:
                del self._learned[min(self._learned, key=self._learned.__getitem__)]
            self._learned[addr] = now
            self._refresh_targets(now)
        elif addr in self._learned:
            self._learned[addr] = now

    def _refresh_targets(self, now: float) -> None:
        for addr, seen in list(self._learned.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self._learned[addr]
        targets = [self.peer] if self.peer else []
        targets += [a for a in self._learned if a != self.peer]
        self._targets = tuple(targets)

    def expire_peers(self) -> None:
        """Drop learned peers silent for longer than :data:`PEER_TIMEOUT_S` (call now and then)."""
        self._refresh_targets(time.monotonic())

    @property
    def targets(self) -> tuple[Address, ...]:
        return self._targets

    def send(self, msg) -> None:
        """Frame (and sign, if a key is set) ``msg`` and send it to every peer of this link;
        None (a builder with nothing to send, e.g. WIND_COV before an estimate) sends nothing."""
        if msg is not None:
            self.mav.send(msg)

    def write(self, buf: bytes) -> None:
        """pymavlink's file interface: ``mav.send`` lands here with the framed bytes."""
        transport = self._transport
        if transport is None:
            return
        for addr in self._targets:
            try:
                transport.sendto(buf, addr)
            except OSError:
                self._counters.inc("tx_error")
        self.sent += 1

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
