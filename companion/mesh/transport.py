"""The mesh's UDP socket: bind (unicast) or join (multicast), fan a datagram out, drain a burst.

Knows bytes and addresses only. Everything received passes the receive budget
(:mod:`.intake`) and the emulated delay (:mod:`.delay`) before it is handed to ``deliver``; what
the bytes mean is :mod:`.verify`'s business.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Callable

from companion.mesh.delay import DelayStage
from companion.mesh.intake import Intake
from companion.mesh.packet import PACKET_SIZE
from companion.mesh.stats import Counters

READ_BATCH = 256  # datagrams drained per readiness callback (asyncio's transport reads one)
RCVBUF_BYTES = 1 << 20


class MeshSocketError(OSError):
    """The mesh socket cannot open (port in use, no such address): the companion exits 3."""


def open_socket(
    address: tuple[str, int], multicast: tuple[str, int] | None, vehicle_id: str
) -> socket.socket:
    """Unicast: bind the vehicle's mesh address. Multicast: bind and join the group."""
    host, port = address
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        if multicast is None:
            sock.bind((host, port))
        else:
            iface = socket.inet_aton(socket.gethostbyname(host))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind(multicast)
            mreq = socket.inet_aton(multicast[0]) + iface
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        where = f"{multicast[0]}:{multicast[1]}" if multicast else f"{host}:{port}"
        raise MeshSocketError(
            exc.errno, f"mesh: cannot bind {where} for {vehicle_id}: {exc.strerror}"
        ) from None
    return sock


class MeshTransport:
    """One node's socket, its destinations, the receive budget and the delay stage."""

    def __init__(
        self,
        destinations: list[tuple[str, int]],
        index: int,
        intake: Intake,
        delay: DelayStage,
        counters: Counters,
        deliver: Callable[[bytes], None],
    ) -> None:
        """``index``: the own vehicle's, offsets the fan-out rotation; ``deliver`` gets every
        datagram admitted (after its delay)."""
        self.destinations = destinations
        self.index = index
        self.intake = intake
        self._delay = delay
        self._counters = counters
        self._deliver = deliver
        self.sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timers: set[asyncio.TimerHandle] = set()
        self.closed = False

    def start(self, sock: socket.socket) -> None:
        """Read ``sock`` from the running loop (closes it if that fails)."""
        loop = asyncio.get_running_loop()
        try:
            loop.add_reader(sock.fileno(), self._read_ready)
        except BaseException:
            sock.close()
            raise
        self.sock, self._loop = sock, loop

    def close(self) -> None:
        self.closed = True
        for handle in self._timers:
            handle.cancel()
        self._timers.clear()
        sock, self.sock = self.sock, None
        if sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(sock.fileno())
            sock.close()

    def send(self, data: bytes) -> None:
        """One copy per destination; a full send buffer drops the copy, never waits."""
        sock = self.sock
        c = self._counters
        for address in self._fan_out():
            try:
                sock.sendto(data, address)  # type: ignore[union-attr]
            except (BlockingIOError, InterruptedError):
                c.send_dropped += 1  # socket buffer full: drop, never queue or wait
            except OSError:
                c.send_errors += 1
        c.sent += 1

    def _fan_out(self) -> list[tuple[str, int]]:
        """This send's destinations: unicast copies start one vehicle further round each send.

        A rate-limited link (tbf, a radio's queue) drops the *last* copies of a burst; with a
        fixed order the same vehicles would always be last and starve (docs/impairment.md), so
        the start rotates with the send count (offset by the own index so senders differ).
        """
        dests = self.destinations
        if len(dests) < 2:
            return dests
        k = (self._counters.sent + self.index) % len(dests)
        return dests[k:] + dests[:k]

    def _read_ready(self) -> None:
        """Drain the socket (bounded): one event-loop wakeup serves a burst of datagrams."""
        sock = self.sock
        if sock is None:
            return
        for _ in range(READ_BATCH):
            try:
                data, addr = sock.recvfrom(PACKET_SIZE + 1)  # longer is cut to 101: still SIZE
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the socket; nothing to read
                self._counters.recv_errors += 1
                return
            if self.intake.admit(addr, time.monotonic()):  # over budget: shed, hostile first
                self._on_datagram(data)

    def _on_datagram(self, data: bytes) -> None:
        if self.closed:
            return
        if self._delay.active:
            loop = asyncio.get_running_loop()
            handle: asyncio.TimerHandle | None = None

            def release() -> None:
                self._timers.discard(handle)  # type: ignore[arg-type]
                self._deliver(data)

            handle = loop.call_later(self._delay.sample(), release)
            self._timers.add(handle)
        else:
            self._deliver(data)
