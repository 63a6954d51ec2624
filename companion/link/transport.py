"""Byte transports under the MAVLink codec: UDP (in/out) and serial, all asyncio.

A transport only moves bytes; framing, signing and PX4 semantics live above it. Receiving is a
bounded queue so a flood from the autopilot can never grow memory: the oldest chunks go first
and are counted. Each chunk is stamped with ``time.monotonic()`` as it comes off the socket, so
the layers above can measure from the moment a message arrived rather than from when the
reader got to it (``received_monotonic``: the stamp of the chunk :meth:`recv` last returned),
and with the address it came from (``received_from``).

A UDP transport never picks its peer itself: with a :class:`~companion.link.latch.AutopilotLatch`
it refuses datagrams from anyone but the latched autopilot before they are queued (so a flood
never displaces the autopilot's datagrams), and ``udpin`` sends only to the latched address.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from typing import Protocol

from companion.link.latch import AutopilotLatch
from companion.link.udp import DrainingEndpoint
from companion.link.url import LinkError, LinkUrl

QUEUE_CHUNKS = 4096


class ByteTransport(Protocol):
    dropped: int
    """Received chunks discarded because the reader fell behind."""
    received_monotonic: float
    """``time.monotonic()`` when the chunk :meth:`recv` last returned came off the socket."""
    received_from: tuple[str, int] | None
    """The UDP address that chunk came from (None on a serial port)."""

    def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...

    def close(self) -> None: ...


class _Inbox:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[float, bytes, tuple | None]] = asyncio.Queue(QUEUE_CHUNKS)
        self.dropped = 0
        self.received_monotonic = 0.0
        self.received_from: tuple[str, int] | None = None

    def put(self, data: bytes, source: tuple[str, int] | None = None, at: float | None = None):
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait((time.monotonic() if at is None else at, data, source))

    async def get(self) -> bytes:
        self.received_monotonic, data, self.received_from = await self.queue.get()
        return data


class UdpTransport(asyncio.DatagramProtocol):
    """``udpin`` binds and talks to the latched autopilot only; ``udpout`` has a fixed peer."""

    def __init__(self, url: LinkUrl, latch: AutopilotLatch | None = None) -> None:
        self.url = url
        self.latch = latch
        self._inbox = _Inbox()
        self._transport: DrainingEndpoint | None = None
        self._fixed_peer: tuple[str, int] | None = (
            (url.host, url.port) if url.scheme == "udpout" else None
        )

    @property
    def dropped(self) -> int:
        return self._inbox.dropped

    @property
    def received_monotonic(self) -> float:
        return self._inbox.received_monotonic

    @property
    def received_from(self) -> tuple[str, int] | None:
        return self._inbox.received_from

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where :meth:`send` goes: the fixed peer, or the latched autopilot's address."""
        if self._fixed_peer is not None:
            return self._fixed_peer
        latched = self.latch.peer if self.latch is not None else None
        return None if latched is None else latched.address

    async def open(self) -> UdpTransport:
        """A socket drained on every wakeup (:mod:`companion.link.udp`): a starved companion
        reads every state that has arrived, not one per event-loop pass, so the newest is used."""
        try:
            if self.url.scheme == "udpin":
                await DrainingEndpoint.open(self, bind=(self.url.host, self.url.port))
            else:
                await DrainingEndpoint.open(self, connect=self._fixed_peer)
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot open UDP socket ({exc.strerror or exc})") from None
        return self

    def connection_made(self, transport) -> None:
        self._transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        source = (addr[0], addr[1])
        if self.latch is not None and not self.latch.admits_address(source):
            return  # shed before queueing or parsing: counted by the latch
        self._inbox.put(data, source)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.: keep going
        pass

    def send(self, data: bytes) -> None:
        peer = self.peer
        if self._transport is None or peer is None:
            return  # udpin before an autopilot was latched: nobody to talk to yet
        with contextlib.suppress(OSError):  # a full buffer or a queued ICMP error: lost, like UDP
            if self.url.scheme == "udpin":
                self._transport.sendto(data, peer)
            else:
                self._transport.sendto(data)

    async def recv(self) -> bytes:
        return await self._inbox.get()

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class SerialTransport:
    """A serial port (TELEM2 at 921600 baud on a Pi/Jetson), read through the event loop."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._inbox = _Inbox()
        self._port = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def dropped(self) -> int:
        return self._inbox.dropped

    @property
    def received_monotonic(self) -> float:
        return self._inbox.received_monotonic

    received_from = None
    """A serial port has one peer and no addresses."""

    async def open(self) -> SerialTransport:
        import serial  # pyserial, only needed on serial links

        try:
            self._port = serial.Serial(
                self.url.device, self.url.baud, timeout=0, write_timeout=0, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"{self.url}: cannot open serial port ({exc})") from None
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._port.fileno(), self._readable)
        return self

    def _readable(self) -> None:
        try:
            data = os.read(self._port.fileno(), 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if data:
            self._inbox.put(data)

    def send(self, data: bytes) -> None:
        if self._port is None:
            return
        with contextlib.suppress(BlockingIOError, InterruptedError):
            os.write(self._port.fileno(), data)

    async def recv(self) -> bytes:
        return await self._inbox.get()

    def close(self) -> None:
        if self._port is not None:
            if self._loop is not None:
                self._loop.remove_reader(self._port.fileno())
            self._port.close()
            self._port = None


async def open_transport(
    url: LinkUrl, latch: AutopilotLatch | None = None
) -> UdpTransport | SerialTransport:
    if url.scheme == "serial":
        return await SerialTransport(url).open()
    return await UdpTransport(url, latch).open()
