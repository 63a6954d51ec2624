"""Byte transports under the MAVLink codec: UDP (in/out) and serial, all asyncio.

A transport only moves bytes; framing, signing and PX4 semantics live above it. Receiving is a
bounded queue so a flood from the autopilot can never grow memory: the oldest chunks go first
and are counted. Each chunk is stamped with ``time.monotonic()`` as it comes off the socket, so
the layers above can measure from the moment a message arrived rather than from when the
reader got to it (``received_monotonic``: the stamp of the chunk :meth:`recv` last returned).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from typing import Protocol

from companion.link.url import LinkError, LinkUrl

QUEUE_CHUNKS = 4096


class ByteTransport(Protocol):
    dropped: int
    """Received chunks discarded because the reader fell behind."""
    received_monotonic: float
    """``time.monotonic()`` when the chunk :meth:`recv` last returned came off the socket."""

    def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...

    def close(self) -> None: ...


class _Inbox:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue(QUEUE_CHUNKS)
        self.dropped = 0
        self.received_monotonic = 0.0

    def put(self, data: bytes) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait((time.monotonic(), data))

    async def get(self) -> bytes:
        self.received_monotonic, data = await self.queue.get()
        return data


class UdpTransport(asyncio.DatagramProtocol):
    """``udpin`` binds and replies to the last peer heard; ``udpout`` talks to a fixed peer."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._inbox = _Inbox()
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = (
            (url.host, url.port) if url.scheme == "udpout" else None
        )

    @property
    def dropped(self) -> int:
        return self._inbox.dropped

    @property
    def received_monotonic(self) -> float:
        return self._inbox.received_monotonic

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    async def open(self) -> UdpTransport:
        loop = asyncio.get_running_loop()
        try:
            if self.url.scheme == "udpin":
                await loop.create_datagram_endpoint(
                    lambda: self, local_addr=(self.url.host, self.url.port)
                )
            else:
                await loop.create_datagram_endpoint(lambda: self, remote_addr=self._peer)
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot open UDP socket ({exc.strerror or exc})") from None
        return self

    def connection_made(self, transport) -> None:
        self._transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        if self.url.scheme == "udpin":
            self._peer = addr[:2]
        self._inbox.put(data)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.: keep going
        pass

    def send(self, data: bytes) -> None:
        if self._transport is None or self._peer is None:
            return  # udpin before the autopilot spoke: nobody to talk to yet
        if self.url.scheme == "udpin":
            self._transport.sendto(data, self._peer)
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


async def open_transport(url: LinkUrl) -> UdpTransport | SerialTransport:
    if url.scheme == "serial":
        return await SerialTransport(url).open()
    return await UdpTransport(url).open()
