"""MAVLink 2 framing over a byte transport, with signing; every byte goes through pymavlink.

The companion identifies itself as an onboard computer (MAV_TYPE_ONBOARD_CONTROLLER from
MAV_COMP_ID_ONBOARD_COMPUTER) on the autopilot's system id, which is also what makes
``sitl-bridge --lockstep`` wait for it (docs/lockstep.md).
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from companion.link import signature
from companion.link.transport import open_transport
from companion.link.url import LinkUrl

COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
# PX4 accepts these unsigned even with signing on; so do we from the autopilot.
UNSIGNED_ALLOWED = frozenset(
    {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS}
)
_SIGNING_EPOCH_US = 1_420_070_400 * 1_000_000  # 2015-01-01, MAVLink's signing epoch


@dataclass
class LinkCounters:
    """What the link dropped and why; reported in telemetry and on shutdown."""

    received: int = 0
    sent: int = 0
    bad_data: int = 0
    bad_signature: int = 0
    foreign: int = 0
    """Well-formed messages from a system other than our autopilot."""
    queue_dropped: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class MavlinkConnection:
    """One MAVLink endpoint. ``async with MavlinkConnection(url, sysid) as link: ...``."""

    def __init__(
        self,
        url: LinkUrl,
        system_id: int,
        component_id: int = COMPANION_COMPONENT,
        signing_key: bytes | None = None,
    ) -> None:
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
            self._mav.signing.allow_unsigned_callback = lambda _mav, msg_id: (
                msg_id in UNSIGNED_ALLOWED
            )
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

    async def __aenter__(self) -> MavlinkConnection:
        self._transport = await open_transport(self.url)
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Pack and send now (UDP sendto / serial write never block the loop)."""
        if self._transport is None:
            return
        self._transport.send(message.pack(self._mav))
        self.counters.sent += 1

    async def messages(self) -> AsyncIterator[mavlink.MAVLink_message]:
        """Every well-formed message received, in order; bad bytes are counted, not raised."""
        while self._transport is not None:
            chunk = await self._transport.recv()
            self.counters.queue_dropped = self._transport.dropped
            self.received_monotonic = getattr(
                self._transport, "received_monotonic", time.monotonic()
            )
            try:
                parsed = self._mav.parse_buffer(chunk) or []
            except Exception:  # pymavlink raises on some malformed signed frames
                self.counters.bad_data += 1
                continue
            for msg in parsed:
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    reason = getattr(msg, "reason", "")
                    if "signature" in str(reason).lower():
                        self.counters.bad_signature += 1
                    else:
                        self.counters.bad_data += 1
                    continue
                self.counters.received += 1
                self.counters.by_type[kind] = self.counters.by_type.get(kind, 0) + 1
                yield msg
