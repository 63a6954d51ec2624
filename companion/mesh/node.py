"""One vehicle's end of the neighbour mesh: signed UDP state out, verified state in.

``async with MeshNode(config, "F1", clock=mission_clock) as mesh:`` binds the vehicle's mesh
address; :meth:`MeshNode.send` fans the state out to every other vehicle (the safety layer needs
all of them, not only the graph's neighbours) or to a multicast group; every datagram received
is verified and either accepted into the neighbour table or dropped and counted by reason.

Time: the node never reads a clock of its own for anything that decides control. Ages, loss and
the stale/future checks use the ``clock`` callable, the receiver's *mission time* (simulation
time under lockstep, time since mission start otherwise). Only latency statistics use wall
clocks. When ``clock`` returns None (no mission clock yet) the timestamp checks are skipped and
ages fall back to the monotonic time since the last packet.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
import time
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion.config import FleetConfig
from companion.control.formation_containment import FleetState
from companion.mesh.clockoffset import OffsetEstimator, outside_window
from companion.mesh.delay import DelayStage
from companion.mesh.intake import Intake
from companion.mesh.packet import (
    PACKET_SIZE,
    STAGE_FLAGS,
    DropReason,
    HealthFlags,
    MeshPacket,
    PacketCodec,
    VehicleState,
)
from companion.mesh.replay import ReplayWindow
from companion.mesh.settings import MeshSettings, parse_mesh_section
from companion.start import from_wire

log = logging.getLogger(__name__)

MissionClock = Callable[[], float | None]

_STAMP_EPS = 1e-9  # stamps are computed the same way on both ends; this only absorbs rounding
_READ_BATCH = 256  # datagrams drained per readiness callback (asyncio's transport reads one)
_RCVBUF_BYTES = 1 << 20
_LATENCY_SAMPLES = 8192
_EVENT_QUEUE = 1024
_OFFSET_MIN_SAMPLES = 20  # a few early, slow packets must not raise a false clock warning


class MeshSocketError(OSError):
    """The mesh socket cannot open (port in use, no such address): the companion exits 3."""


class NeighbourStatus(StrEnum):
    PENDING = "pending"
    """Not heard yet; declared lost if still silent ``timeout_s`` after the node started."""
    ALIVE = "alive"
    """Heard within ``timeout_s``."""
    LOST = "lost"
    """Silent for more than ``timeout_s``; recovered by its next accepted packet."""


class MeshEventKind(StrEnum):
    HEARD = "heard"
    """First accepted packet from a vehicle."""
    LOST = "lost"
    """A vehicle went silent for longer than ``timeout_s``."""
    RECOVERED = "recovered"
    """A lost vehicle's packets are accepted again."""


@dataclass(frozen=True)
class MeshEvent:
    """A change in a neighbour's status, for the state machine and the events log."""

    kind: MeshEventKind
    """What happened."""
    vehicle: str
    """Vehicle id."""
    index: int
    """Vehicle index in the fleet file."""
    mission_time: float | None
    """Receiver's mission clock when it was noticed."""
    age_s: float
    """Age of the vehicle's latest state then (inf if never heard)."""


@dataclass(frozen=True)
class MeshSnapshot:
    """Everything the control law needs from the mesh, in fleet-file order.

    ``fleet`` rows of vehicles never heard are zeros (never NaN: the containment product
    W @ xi multiplies every leader row, so one NaN row would poison every follower); rows of
    lost vehicles keep their last state. Decide with ``known`` / ``lost`` (or the degradation
    policy) whether a row may be used.
    """

    mission_time: float | None
    """Receiver's mission clock at the snapshot."""
    fleet: FleetState
    """States of every vehicle; the own row is the state given to ``snapshot`` or last sent."""
    ages: np.ndarray
    """(N,) age of each row's state, s (own 0, never heard inf)."""
    known: np.ndarray
    """(N,) bool: a state is held for the vehicle (the own row always)."""
    lost: np.ndarray
    """(N,) bool: declared lost (silent for more than ``timeout_s``)."""
    flags: tuple[HealthFlags, ...]
    """Each vehicle's broadcast mode/health bits (own: last sent)."""

    @property
    def fresh(self) -> np.ndarray:
        """(N,) bool: known and not lost."""
        return self.known & ~self.lost


@dataclass(frozen=True)
class LatencyStats:
    """One-way latency from the sender's wall-clock stamp to acceptance (the ring's packets)."""

    count: int
    """Samples in the window."""
    min_ms: float
    """Smallest, ms (NaN without samples)."""
    p50_ms: float
    """Median, ms."""
    p99_ms: float
    """99th percentile, ms."""
    max_ms: float
    """Largest, ms."""


@dataclass(frozen=True)
class PeerStats:
    """One other vehicle as seen by this node."""

    vehicle: str
    """Vehicle id."""
    status: NeighbourStatus
    """Current status."""
    received: int
    """Packets accepted since its first (or its restart)."""
    expected: int
    """Sequence span seen: highest - first + 1."""
    loss_ratio: float
    """1 - received / expected (0 with nothing expected)."""
    restarts: int
    """Times its sequence went back (a restarted companion) and the window was reset."""
    age_s: float
    """Age of its latest state, s."""
    clock_offset_s: float = math.nan
    """Our clock minus its clock plus the link's delay floor (:mod:`.clockoffset`), s."""
    clock_outside_window: bool = False
    """That offset alone puts its packets outside the freshness window (warned once)."""


@dataclass(frozen=True)
class MeshStats:
    """Counters since the node started."""

    sent: int
    """Packets encoded and handed to the socket (one per send, whatever the fan-out)."""
    send_errors: int
    """Socket errors reported on sending, and states that could not be encoded."""
    send_dropped: int
    """Datagram copies dropped because the socket's send buffer was full (never queued)."""
    datagrams: int
    """Datagrams received (before verification)."""
    accepted: int
    """Datagrams accepted."""
    dropped: Mapping[DropReason, int]
    """Datagrams dropped, per reason."""
    latency: LatencyStats
    """One-way latency of accepted packets."""
    peers: tuple[PeerStats, ...]
    """Every other vehicle, fleet order."""
    events_dropped: int
    """Events lost because nobody drained the event queue."""
    recv_errors: int = 0
    """Socket errors reported while receiving (queued ICMP errors and the like)."""


class _Peer:
    __slots__ = (
        "address",
        "clock",
        "clock_warned",
        "first_seq",
        "id",
        "index",
        "last",
        "last_mono",
        "previous",
        "primed_us",
        "ready_us",
        "received",
        "restarts",
        "status",
        "window",
    )

    def __init__(self, index: int, vid: str, address: tuple[str, int], window: int) -> None:
        self.index = index
        self.id = vid
        self.address = address
        self.status = NeighbourStatus.PENDING
        self.window = ReplayWindow(window)
        self.last: MeshPacket | None = None
        self.previous: MeshPacket | None = None
        """The packet ``last`` replaced: what a lockstep tick uses when ``last`` is too new."""
        self.last_mono = 0.0
        self.received = 0
        self.first_seq = 0
        self.restarts = 0
        self.clock = OffsetEstimator()
        self.clock_warned = False
        self.ready_us: int | None = None
        self.primed_us: int | None = None
        """Its start-agreement announcements (fleet µs; :mod:`companion.start`)."""


_CLOSED = object()


class MeshNode:
    """The mesh endpoint of one vehicle; an async context manager owning its socket."""

    def __init__(
        self,
        config: FleetConfig,
        vehicle_id: str,
        *,
        clock: MissionClock,
        settings: MeshSettings | None = None,
        on_event: Callable[[MeshEvent], None] | None = None,
        latency_samples: int = _LATENCY_SAMPLES,
    ) -> None:
        """``latency_samples``: size of the ring of one-way latencies kept for statistics."""
        self.config = config
        self.settings = settings if settings is not None else parse_mesh_section(config)
        me = config.vehicle(vehicle_id)
        self.vehicle_id = vehicle_id
        self.index = me.index
        self.address = me.mesh_address
        self._clock = clock
        self._on_event = on_event
        s = self.settings
        n = len(config.vehicles)
        self._codec = PacketCodec(s.key, config.fleet.name, n)
        self._peers: list[_Peer | None] = [
            None if v.index == me.index else _Peer(v.index, v.id, v.mesh_address, s.replay_window)
            for v in config.vehicles
        ]
        self._others = [p for p in self._peers if p is not None]
        self._destinations = (
            [s.multicast] if s.multicast is not None else [p.address for p in self._others]
        )
        self._period = 1.0 / s.rate_hz
        self._delay = DelayStage(s.delay_ms, s.jitter_ms, s.seed + me.index)
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: asyncio.TaskGroup | None = None
        self._watcher: asyncio.Task[None] | None = None
        self._timers: set[asyncio.TimerHandle] = set()
        self._waiters: list[asyncio.Future[None]] = []
        self._events: asyncio.Queue[object] = asyncio.Queue(_EVENT_QUEUE)
        self._closed = False
        self._seq = time.time_ns() // 1000  # µs since the epoch: a restart continues upwards
        self._own: VehicleState | None = None
        self._last_sent_time: float | None = None
        self._last_announce: float | None = None
        self._start_time: float | None = None
        self._start_mono = time.monotonic()
        self._latency = np.full(max(1, latency_samples), np.nan)
        self._latency_n = 0
        self._sent = self._send_errors = self._send_dropped = 0
        self._datagrams = self._accepted = self._events_dropped = self._recv_errors = 0
        self._dropped = dict.fromkeys(DropReason, 0)
        self._intake = Intake.for_fleet(
            [p.address for p in self._others], s.multicast is not None, s.rate_hz
        )

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> MeshNode:
        loop = asyncio.get_running_loop()
        sock = self._open_socket()
        try:
            loop.add_reader(sock.fileno(), self._read_ready)
        except BaseException:
            sock.close()
            raise
        self._sock, self._loop = sock, loop
        self._start_mono = time.monotonic()
        self._start_time = self._clock()
        self._tasks = asyncio.TaskGroup()
        await self._tasks.__aenter__()
        self._watcher = self._tasks.create_task(self._watch(), name=f"mesh-watch-{self.vehicle_id}")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        self._closed = True
        for handle in self._timers:
            handle.cancel()
        self._timers.clear()
        sock, self._sock = self._sock, None
        if sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(sock.fileno())
            sock.close()
        self._wake()
        if self._events.full():
            self._events.get_nowait()
        self._events.put_nowait(_CLOSED)
        if self._tasks is not None:
            tasks, self._tasks = self._tasks, None
            if self._watcher is not None:
                self._watcher.cancel()
            await tasks.__aexit__(None, None, None)

    def _open_socket(self) -> socket.socket:
        """Unicast: bind the vehicle's mesh address. Multicast: bind and join the group."""
        host, port = self.address
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            group = self.settings.multicast
            if group is None:
                sock.bind((host, port))
            else:
                iface = socket.inet_aton(socket.gethostbyname(host))
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                sock.bind(group)
                mreq = socket.inet_aton(group[0]) + iface
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            where = f"{group[0]}:{group[1]}" if group else f"{host}:{port}"
            raise MeshSocketError(
                exc.errno, f"mesh: cannot bind {where} for {self.vehicle_id}: {exc.strerror}"
            ) from None
        return sock

    @property
    def local_address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("mesh node is not running (use `async with`)")
        return self._sock.getsockname()[:2]

    # -- sending -----------------------------------------------------------------------------

    def send(self, state: VehicleState, *, force: bool = False) -> bool:
        """Sign and fan out ``state``; never blocks. False when skipped or not encodable.

        Sends at most ``rate_hz`` by the state's mission time (a step less than 0.9 of a period
        after the last one is skipped) unless ``force`` (e.g. right after a mode change).
        """
        sock = self._sock
        if sock is None or self._closed:
            raise RuntimeError("mesh node is not running (use `async with`)")
        last = self._last_sent_time
        if not force and last is not None:
            dt = state.mission_time - last
            if 0.0 <= dt < 0.9 * self._period:
                return False
        try:
            data = self._codec.encode(self.index, self._seq, time.time_ns(), state)
        except (OverflowError, struct.error, TypeError, ValueError, IndexError):
            self._send_errors += 1
            return False
        self._seq += 1
        self._last_sent_time = state.mission_time
        self._own = state
        for address in self._fan_out():
            try:
                sock.sendto(data, address)
            except (BlockingIOError, InterruptedError):
                self._send_dropped += 1  # socket buffer full: drop, never queue or wait
            except OSError:
                self._send_errors += 1
        self._sent += 1
        return True

    def _fan_out(self) -> list[tuple[str, int]]:
        """This send's destinations: unicast copies start one vehicle further round each send.

        A rate-limited link (tbf, a radio's queue) drops the *last* copies of a burst; with a
        fixed order the same vehicles would always be last and starve (docs/impairment.md), so
        the start rotates with the send count (offset by the own index so senders differ).
        """
        dests = self._destinations
        if len(dests) < 2:
            return dests
        k = (self._sent + self.index) % len(dests)
        return dests[k:] + dests[:k]

    # -- receiving ---------------------------------------------------------------------------

    def _read_ready(self) -> None:
        """Drain the socket (bounded): one event-loop wakeup serves a burst of datagrams."""
        sock = self._sock
        if sock is None:
            return
        for _ in range(_READ_BATCH):
            try:
                data, addr = sock.recvfrom(PACKET_SIZE + 1)  # longer is cut to 101: still SIZE
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the socket; nothing to read
                self._recv_errors += 1
                return
            if self._intake.admit(addr, time.monotonic()):  # over budget: shed, hostile first
                self._on_datagram(data)

    def _on_datagram(self, data: bytes) -> None:
        if self._closed:
            return
        if self._delay.active:
            loop = asyncio.get_running_loop()
            handle: asyncio.TimerHandle | None = None

            def release() -> None:
                self._timers.discard(handle)  # type: ignore[arg-type]
                self._process(data)

            handle = loop.call_later(self._delay.sample(), release)
            self._timers.add(handle)
        else:
            self._process(data)

    def _drop(self, why: DropReason) -> None:
        self._dropped[why] += 1

    def _process(self, data: bytes) -> None:
        self._datagrams += 1
        pkt = self._codec.decode(data)
        if isinstance(pkt, DropReason):
            self._drop(pkt)
            return
        peer = self._peers[pkt.sender]
        if peer is None:
            self._drop(DropReason.OWN)
            return
        why = peer.window.check(pkt.seq)
        if why is DropReason.REPLAY:
            self._drop(why)
            return
        self._clock_sample(peer, pkt)
        if pkt.flags & STAGE_FLAGS:
            self._stage(peer, pkt, why)
            return
        now = self._clock()
        if now is not None:
            if pkt.mission_time < now - self.settings.stale_after_s:
                self._drop(DropReason.STALE)
                return
            if pkt.mission_time > now + self.settings.future_tolerance_s:
                self._drop(DropReason.FUTURE)
                return
        if why is DropReason.WINDOW:
            # Below the window yet newer than anything it sent: the sender restarted with a
            # lower sequence. A replay cannot pass here, its mission time is not newer.
            if peer.last is None or not pkt.mission_time > peer.last.mission_time:
                self._drop(why)
                return
            peer.window.reset(pkt.seq)
            peer.first_seq, peer.received = pkt.seq, 0
            peer.restarts += 1
        else:
            if peer.window.top is None:
                peer.first_seq = pkt.seq
            peer.window.commit(pkt.seq)
        self._accepted += 1
        peer.received += 1
        ring = self._latency
        ring[self._latency_n % len(ring)] = (time.time_ns() - pkt.wall_ns) * 1e-6
        self._latency_n += 1
        if peer.last is None or pkt.mission_time >= peer.last.mission_time:
            if peer.last is not None and pkt.mission_time > peer.last.mission_time:
                peer.previous = peer.last
            peer.last = pkt
            peer.last_mono = time.monotonic()
        if peer.status is not NeighbourStatus.ALIVE:
            kind = (
                MeshEventKind.HEARD
                if peer.status is NeighbourStatus.PENDING
                else MeshEventKind.RECOVERED
            )
            peer.status = NeighbourStatus.ALIVE
            self._emit(kind, peer, now, self._age(peer, now, time.monotonic()))
        if self._waiters:
            self._wake()

    def _stage(self, peer: _Peer, pkt: MeshPacket, why: DropReason | None) -> None:
        """A start-agreement announcement: its stamp is a fleet time, not a mission time, so
        it skips the freshness checks and never becomes the peer's state."""
        if why is DropReason.WINDOW:
            self._drop(why)
            return
        if peer.window.top is None:
            peer.first_seq = pkt.seq
        peer.window.commit(pkt.seq)
        self._accepted += 1
        peer.received += 1
        peer.last_mono = time.monotonic()
        if peer.status is NeighbourStatus.LOST:  # silent before it could send: not lost now
            peer.status = NeighbourStatus.PENDING
        if pkt.flags & HealthFlags.PRIMED:
            peer.primed_us = from_wire(pkt.mission_time)
        elif pkt.flags & HealthFlags.READY:
            peer.ready_us = from_wire(pkt.mission_time)

    def stage_times(self) -> list[tuple[int | None, int | None]]:
        """Per vehicle (fleet order; own row empty): (READY, PRIMED) fleet µs heard."""
        return [(None, None) if p is None else (p.ready_us, p.primed_us) for p in self._peers]

    def announce(self, state: VehicleState, pace_s: float) -> bool:
        """Before the start: send a READY/PRIMED announcement (``state.flags``, its stage time
        in ``state.mission_time``) at most ``rate_hz`` by ``pace_s`` (the tick's time)."""
        last = self._last_announce
        if last is not None and 0.0 <= pace_s - last < 0.9 * self._period:
            return False
        self._last_announce = pace_s
        return self.send(state, force=True)

    def _clock_sample(self, peer: _Peer, pkt: MeshPacket) -> None:
        """Feed the sender's clock offset estimate; one warning line when it leaves the
        freshness window (its packets would all be dropped) and again if it comes back."""
        peer.clock.add(time.time_ns(), pkt.wall_ns)
        if peer.clock.samples < _OFFSET_MIN_SAMPLES:
            return
        s = self.settings
        offset = peer.clock.offset_s
        bad = outside_window(offset, s.stale_after_s, s.future_tolerance_s)
        if bad and not peer.clock_warned:
            log.warning(
                "mesh: %s's clock is %+.3f s from %s's, outside the freshness window "
                "(+%g / -%g s): its packets are dropped; check NTP/chrony/PTP on both",
                peer.id,
                -offset,
                self.vehicle_id,
                s.stale_after_s,
                s.future_tolerance_s,
            )
        elif peer.clock_warned and not bad:
            log.warning("mesh: %s's clock is back within the freshness window", peer.id)
        peer.clock_warned = bad

    def clock_offsets(self) -> dict[str, float]:
        """Each heard neighbour's clock offset estimate, s (:mod:`.clockoffset`)."""
        return {p.id: p.clock.offset_s for p in self._others if p.clock.samples}

    @property
    def clock_warnings(self) -> frozenset[str]:
        """Neighbours whose clock offset alone puts their packets outside the window."""
        return frozenset(p.id for p in self._others if p.clock_warned)

    # -- ages, loss, events ------------------------------------------------------------------

    def _age(self, peer: _Peer, now: float | None, mono: float) -> float:
        last = peer.last
        if now is not None:
            if last is not None:
                return max(0.0, now - last.mission_time)
            if self._start_time is None:
                self._start_time = now
            return max(0.0, now - self._start_time)
        # before the start, announcements (counted in received) keep a neighbour from being lost
        heard = last is not None or peer.received > 0
        return mono - (peer.last_mono if heard else self._start_mono)

    def _update_losses(self) -> float | None:
        now = self._clock()
        mono = time.monotonic()
        timeout = self.settings.timeout_s
        changed = False
        for peer in self._others:
            if peer.status is NeighbourStatus.LOST:
                continue
            age = self._age(peer, now, mono)
            if age > timeout:
                peer.status = NeighbourStatus.LOST
                self._emit(MeshEventKind.LOST, peer, now, age if peer.last else math.inf)
                changed = True
        if changed:
            self._wake()
        return now

    def _emit(self, kind: MeshEventKind, peer: _Peer, now: float | None, age: float) -> None:
        event = MeshEvent(kind, peer.id, peer.index, now, age)
        if self._events.full():
            self._events.get_nowait()
            self._events_dropped += 1
        self._events.put_nowait(event)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:  # a faulty callback must not break the receive path
                log.exception("mesh: on_event callback failed for %s", event)

    async def _watch(self) -> None:
        """Declares silent vehicles lost even while nobody asks for snapshots."""
        period = min(0.05, self.settings.timeout_s / 5.0)
        while True:
            await asyncio.sleep(period)
            self._update_losses()

    async def events(self) -> AsyncIterator[MeshEvent]:
        """Status changes (heard, lost, recovered) in order; ends when the node closes."""
        while True:
            item = await self._events.get()
            if item is _CLOSED:
                return
            yield item  # type: ignore[misc]

    # -- what the control loop reads ---------------------------------------------------------

    def status(self, vehicle_id: str) -> NeighbourStatus:
        peer = self._peers[self.config.vehicle(vehicle_id).index]
        if peer is None:
            raise ValueError(f"{vehicle_id} is this node's own vehicle")
        return peer.status

    @property
    def lost(self) -> frozenset[str]:
        """Ids of the vehicles currently declared lost."""
        return frozenset(p.id for p in self._others if p.status is NeighbourStatus.LOST)

    def snapshot(self, own: VehicleState | None = None, until: float | None = None) -> MeshSnapshot:
        """Fleet state for the control law, ages and masks; evaluates losses first.

        ``until`` (lockstep): use each vehicle's newest state stamped no later than this mission
        time, so whether a neighbour's current-tick packet has already arrived cannot change
        what the law sees (docs/lockstep.md, determinism).
        """
        now = self._update_losses()
        mono = time.monotonic()
        n = len(self._peers)
        pos = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        yaw = np.zeros(n)
        yaw_rate = np.zeros(n)
        acc = np.zeros((n, 4))
        ages = np.full(n, math.inf)
        known = np.zeros(n, dtype=bool)
        lost = np.zeros(n, dtype=bool)
        flags = [HealthFlags(0)] * n
        own = own if own is not None else self._own
        for k, peer in enumerate(self._peers):
            if peer is None:
                if own is not None:
                    pos[k], vel[k] = own.position, own.velocity
                    yaw[k], yaw_rate[k], acc[k] = own.yaw, own.yaw_rate, own.command
                    flags[k] = own.flags
                ages[k] = 0.0
                known[k] = True
                continue
            lost[k] = peer.status is NeighbourStatus.LOST
            p = peer.last
            if (
                until is not None
                and p is not None
                and p.mission_time > until + _STAMP_EPS
                and peer.previous is not None
            ):
                p = peer.previous
            if p is None:
                continue
            pos[k], vel[k], yaw[k], yaw_rate[k], acc[k] = (
                p.position,
                p.velocity,
                p.yaw,
                p.yaw_rate,
                p.command,
            )
            flags[k] = p.flags
            ages[k] = (
                self._age(peer, now, mono)
                if p is peer.last
                else (
                    max(0.0, now - p.mission_time)
                    if now is not None
                    else self._age(peer, now, mono)
                )
            )
            known[k] = True
        return MeshSnapshot(
            now, FleetState(pos, vel, yaw, yaw_rate, acc), ages, known, lost, tuple(flags)
        )

    def latest(self, vehicle_id: str) -> MeshPacket | None:
        """The newest accepted packet from a vehicle (None if never heard)."""
        peer = self._peers[self.config.vehicle(vehicle_id).index]
        return None if peer is None else peer.last

    # -- lockstep ----------------------------------------------------------------------------

    def behind(self, stamp: float) -> tuple[str, ...]:
        """Vehicles not lost whose latest state is older than ``stamp`` (what wait_for awaits)."""
        out = []
        for peer in self._others:
            if peer.status is NeighbourStatus.LOST:
                continue
            if peer.last is None or peer.last.mission_time < stamp - _STAMP_EPS:
                out.append(peer.id)
        return tuple(out)

    async def wait_for(self, stamp: float, timeout: float) -> bool:
        """Wait until every vehicle not lost has sent a state stamped >= ``stamp``.

        Pending vehicles (not heard yet, still within ``timeout_s`` of the start) are waited
        for; lost ones are not. Returns False when ``timeout`` (wall seconds) passed first or the
        node closed; the caller then computes with what it has (docs/lockstep.md).
        """
        self._update_losses()
        if not self.behind(stamp):
            return True
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(timeout):
                while self.behind(stamp):
                    if self._closed:
                        return False
                    fut: asyncio.Future[None] = loop.create_future()
                    self._waiters.append(fut)
                    await fut
        except TimeoutError:
            return False
        return True

    def _wake(self) -> None:
        waiters, self._waiters = self._waiters, []
        for fut in waiters:
            if not fut.done():
                fut.set_result(None)

    # -- statistics --------------------------------------------------------------------------

    def stats(self) -> MeshStats:
        now = self._clock()
        mono = time.monotonic()
        filled = self.latency_samples()
        if filled.size:
            p50, p99 = np.percentile(filled, [50.0, 99.0])
            latency = LatencyStats(
                int(filled.size), float(filled.min()), float(p50), float(p99), float(filled.max())
            )
        else:
            latency = LatencyStats(0, math.nan, math.nan, math.nan, math.nan)
        peers = []
        for p in self._others:
            top = p.window.top
            expected = 0 if top is None else top - p.first_seq + 1
            peers.append(
                PeerStats(
                    p.id,
                    p.status,
                    p.received,
                    expected,
                    1.0 - p.received / expected if expected else 0.0,
                    p.restarts,
                    self._age(p, now, mono) if p.last is not None else math.inf,
                    p.clock.offset_s,
                    p.clock_warned,
                )
            )
        return MeshStats(
            self._sent,
            self._send_errors,
            self._send_dropped,
            self._datagrams,
            self._accepted,
            dict(self._dropped),
            latency,
            tuple(peers),
            self._events_dropped,
            self._recv_errors,
        )

    def receive_counters(self) -> dict:
        """The receive path's counters, cheap enough for every telemetry message (no latency
        percentiles, unlike :meth:`stats`): ``datagrams``, ``accepted`` and ``dropped``, the
        non-zero drops per :class:`DropReason` value."""
        return {
            "datagrams": self._datagrams,
            "accepted": self._accepted,
            "dropped": {r.value: c for r, c in self._dropped.items() if c},
            "clock_offset_ms": {k: round(1e3 * v, 3) for k, v in self.clock_offsets().items()},
            "clock_warning": sorted(self.clock_warnings),
            "shed": self._intake.counters(),
        }

    def latency_samples(self) -> np.ndarray:
        """The latencies kept (ms, oldest first once the ring has wrapped); a copy."""
        ring, n = self._latency, self._latency_n
        if n <= len(ring):
            return ring[:n].copy()
        k = n % len(ring)
        return np.concatenate([ring[k:], ring[:k]])

    def reset_latency(self) -> None:
        """Forget latency samples (a benchmark's warm-up)."""
        self._latency[:] = np.nan
        self._latency_n = 0
