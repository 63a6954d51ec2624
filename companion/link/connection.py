"""MAVLink 2 framing over a byte transport, with signing; every byte goes through pymavlink.

The companion identifies itself as an onboard computer (MAV_TYPE_ONBOARD_CONTROLLER from
MAV_COMP_ID_ONBOARD_COMPUTER) on the autopilot's system id, which is also what makes
``sitl-bridge --lockstep`` wait for it (docs/lockstep.md).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator

from pymavlink.dialects.v20 import common as mavlink

from companion.link import signature
from companion.link.latch import DEFAULT_LINK_TIMEOUT_S, AutopilotLatch, LinkCounters, Peer
from companion.link.transport import open_transport
from companion.link.url import LinkUrl

log = logging.getLogger("companion.link")

COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
_SIGNING_EPOCH_US = 1_420_070_400 * 1_000_000  # 2015-01-01, MAVLink's signing epoch
YIELD_EVERY_CHUNKS = 32
"""Receiving hands the event loop back at least this often, however full its queue."""

__all__ = ["COMPANION_COMPONENT", "LinkCounters", "MavlinkConnection"]


class MavlinkConnection:
    """One MAVLink endpoint to one autopilot. ``async with MavlinkConnection(url, sysid) as link``.

    With a signing key every message from the autopilot must be signed, HEARTBEAT included
    (PX4 signs everything it sends once it has a key, docs/sitl-bridge.md). Whatever is not a
    well-formed message from the latched autopilot (:mod:`companion.link.latch`) is dropped and
    counted in :attr:`counters`; :meth:`accept` is that whole receive rule, bytes in, messages
    out, with no socket.
    """

    def __init__(
        self,
        url: LinkUrl,
        system_id: int,
        component_id: int = COMPANION_COMPONENT,
        signing_key: bytes | None = None,
        link_timeout_s: float = DEFAULT_LINK_TIMEOUT_S,
        autopilot_system: int | None = None,
    ) -> None:
        """``system_id``: ours, which is also the autopilot's unless ``autopilot_system``."""
        self.url = url
        self.counters = LinkCounters()
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        signature.install(self._mav)  # pymavlink's own check lets a forged frame block the link
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("MAVLink signing keys are 32 bytes")
            self._mav.signing.secret_key = signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 0
            self._mav.signing.timestamp = self._signing_now()
            self._mav.signing.allow_unsigned_callback = _refuse_unsigned
        self.latch = AutopilotLatch(
            system_id if autopilot_system is None else autopilot_system,
            self.counters,
            timeout_s=link_timeout_s,
            require_signed=signing_key is not None,
        )
        self._datagrams = url.scheme != "serial"
        self._transport = None
        self.received_monotonic = 0.0
        """``time.monotonic()`` when the message :meth:`messages` last yielded came off the
        socket (its datagram's arrival, stamped by the transport)."""

    @staticmethod
    def _signing_now() -> int:
        return max(0, (time.time_ns() // 1000 - _SIGNING_EPOCH_US) // 10)

    @property
    def codec(self) -> mavlink.MAVLink:
        """The pymavlink codec, for ``*_encode`` message constructors."""
        return self._mav

    @property
    def peer(self) -> Peer | None:
        """The latched autopilot (None until its first valid HEARTBEAT)."""
        return self.latch.peer

    async def __aenter__(self) -> MavlinkConnection:
        self._transport = await open_transport(self.url, self.latch)
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
            log.info("link %s: %s", self.url, self.counters.summary())

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Pack and send now, to the latched autopilot only (never blocks the loop)."""
        if self._transport is None:
            return
        self._transport.send(message.pack(self._mav))
        self.counters.sent += 1

    async def messages(self) -> AsyncIterator[mavlink.MAVLink_message]:
        """Every well-formed message from the latched autopilot, in order."""
        chunks = 0
        while self._transport is not None:
            chunk = await self._transport.recv()
            chunks += 1
            if chunks % YIELD_EVERY_CHUNKS == 0:
                await asyncio.sleep(0)  # a full queue never suspends recv(): let others run
            if self._transport is None:
                return
            self.counters.queue_dropped = self._transport.dropped
            for msg in self.accept(
                chunk, self._transport.received_from, self._transport.received_monotonic
            ):
                yield msg

    def accept(
        self, chunk: bytes, source: tuple[str, int] | None = None, at: float | None = None
    ) -> list[mavlink.MAVLink_message]:
        """The messages of one received chunk that come from the latched autopilot.

        ``source``: the UDP address it came from (None: serial); ``at``: its arrival
        (``time.monotonic()``). Bad bytes, bad or missing signatures and other senders are
        counted by reason, never raised.
        """
        self.received_monotonic = time.monotonic() if at is None else at
        signing = self._mav.signing
        bad_sig, refused = signing.badsig_count, signing.reject_count
        try:
            parsed = self._mav.parse_buffer(chunk) or []
        except Exception:  # pymavlink raises on some malformed signed frames
            parsed = []
            self.counters.drop("bad_data")
        if self._datagrams and self._mav.buf_len() > 0:
            self.counters.drop("bad_data")  # UDP keeps frames whole: a cut one is garbage
            self._discard_partial()
        if signing.badsig_count != bad_sig:
            self.counters.drop("bad_signature", signing.badsig_count - bad_sig)
        unsigned = (signing.reject_count - refused) - (signing.badsig_count - bad_sig)
        if unsigned > 0:
            self.counters.drop("unsigned", unsigned)
        out = []
        for msg in parsed:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" not in str(getattr(msg, "reason", "")).lower():
                    self.counters.drop("bad_data")
                continue  # signature failures were counted from pymavlink's tallies
            if kind.startswith("UNKNOWN"):
                self.counters.drop("unknown_message")  # an id we cannot check (no CRC extra)
                continue
            if not self.latch.admit(msg, source, self.received_monotonic):
                continue
            self.counters.received += 1
            self.counters.by_type[kind] = self.counters.by_type.get(kind, 0) + 1
            out.append(msg)
        return out

    def _discard_partial(self) -> None:
        """Forget a frame cut short by the end of its datagram, so it cannot eat the next."""
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2


def _refuse_unsigned(_mav, _msg_id: int) -> bool:
    """No exceptions: PX4 signs every message it sends once it has a key."""
    return False
