"""UDP sockets read in bursts: every wakeup empties the socket (both ends of a MAVLink link).

asyncio's datagram transport reads *one* datagram per event-loop iteration. A realtime bridge
that falls behind runs several ticks per iteration (catch-up), so it read about one setpoint
per catch-up burst while its companions sent one per tick: the kernel's receive queue filled
(≈ 240 datagrams, 2.4 s of setpoints at 100 Hz), the plant flew setpoints seconds old, and
everything after the full queue (PARAM_SET, commands) was dropped by the kernel. A starved
companion had the same queue in front of its autopilot's states (≈ 48 datagrams seen at load
19). A real PX4's MAVLink receiver reads whatever is pending each time it polls. Here each
socket is registered with ``add_reader`` and drained up to :data:`READ_BUDGET` datagrams per
wakeup; the bridge's clock drivers also drain every socket right before each tick, so a tick
always acts on the newest input. The bridge (``sitl_bridge.bridge.runner``) and the companion
(:mod:`companion.link.transport`) share this one implementation.
"""

from __future__ import annotations

import asyncio
import socket

READ_BUDGET = 1024
"""Datagrams read from one socket per drain; the rest wait for the next (level-triggered)."""
MAX_DATAGRAM = 65535
"""Largest UDP payload read (a MAVLink 2 frame is at most 280 bytes)."""


class DrainingEndpoint:
    """A bound, non-blocking UDP socket feeding a :class:`asyncio.DatagramProtocol`.

    Offers the two transport methods the bridge's links use (``sendto``, ``close``).
    """

    def __init__(self, sock: socket.socket, protocol: asyncio.DatagramProtocol) -> None:
        self._sock: socket.socket | None = sock
        self._protocol = protocol
        self._loop: asyncio.AbstractEventLoop | None = None
        self.read = 0
        """Datagrams read so far."""

    @classmethod
    async def open(
        cls,
        protocol: asyncio.DatagramProtocol,
        bind: tuple[str, int] | None = None,
        connect: tuple[str, int] | None = None,
    ) -> DrainingEndpoint:
        """Bind ``bind`` (or an ephemeral port) and, with ``connect``, receive from that peer
        only (``udpout``); start reading. Raises OSError (socket.gaierror too) on failure."""
        where = bind if bind is not None else connect
        if where is None:
            raise ValueError("a UDP endpoint needs an address to bind or connect")
        family = socket.getaddrinfo(where[0], where[1], type=socket.SOCK_DGRAM)[0][0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if bind is not None:
                sock.bind(bind)
            if connect is not None:
                sock.connect(connect)
        except BaseException:
            sock.close()
            raise
        endpoint = cls(sock, protocol)
        endpoint._loop = asyncio.get_running_loop()
        endpoint._loop.add_reader(sock.fileno(), endpoint.drain)
        protocol.connection_made(endpoint)  # type: ignore[arg-type]
        return endpoint

    def drain(self, budget: int = READ_BUDGET) -> int:
        """Hand every pending datagram (at most ``budget``) to the protocol; returns the count."""
        n = 0
        for _ in range(budget):
            if self._sock is None:
                break
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # an ICMP error queued on the socket: report, keep reading
                self._protocol.error_received(exc)
                continue
            n += 1
            self._protocol.datagram_received(data, addr)
        self.read += n
        return n

    def sendto(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        """Send now or not at all (a full socket buffer raises BlockingIOError, an OSError);
        ``addr`` None: to the connected peer."""
        if self._sock is None:
            return
        if addr is None:
            self._sock.send(data)
        else:
            self._sock.sendto(data, addr)

    def get_extra_info(self, name: str, default=None):
        if name == "sockname" and self._sock is not None:
            return self._sock.getsockname()
        return default

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is None:
            return
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(sock.fileno())
        sock.close()
        self._protocol.connection_lost(None)
