"""One vehicle's end of the neighbour mesh: signed UDP state out, verified state in.

``async with MeshNode(config, "F1", clock=mission_clock) as mesh:`` binds the vehicle's mesh
address; :meth:`MeshNode.send` fans the state out to every other vehicle (the safety layer needs
all of them, not only the graph's neighbours) or to a multicast group; every datagram received
is verified and either accepted into the neighbour table or dropped and counted by reason.

The node is a facade over four parts: :mod:`.transport` (the socket, fan-out, receive budget
and delay), :mod:`.verify` (signature, anti-replay, freshness), :mod:`.neighbours` (the table,
ages, loss, the law's snapshot) and :mod:`.stats` (counters and latencies). It keeps what ties
them together: the send rate, events, the loss watcher and the lockstep wait.

Time: the node never reads a clock of its own for anything that decides control. Ages, loss and
the stale/future checks use the ``clock`` callable, the receiver's *mission time* (simulation
time under lockstep, time since mission start otherwise). Only latency statistics use wall
clocks. When ``clock`` returns None (no mission clock yet) the timestamp checks are skipped and
ages fall back to the monotonic time since the last packet.
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
import time
from collections.abc import AsyncIterator, Callable

import numpy as np

from companion.config import FleetConfig
from companion.mesh.delay import DelayStage
from companion.mesh.intake import Intake
from companion.mesh.kernel_filter import attach as attach_filter
from companion.mesh.kernel_filter import kernel_drops
from companion.mesh.neighbours import (
    MeshEvent,
    MeshEventKind,
    MeshSnapshot,
    Neighbour,
    NeighbourStatus,
    NeighbourTable,
)
from companion.mesh.packet import MAGIC, PACKET_SIZE, VERSION, MeshPacket, PacketCodec, VehicleState
from companion.mesh.settings import MeshSettings, parse_mesh_section
from companion.mesh.stats import Counters, LatencyStats, MeshStats, PeerStats, peer_stats
from companion.mesh.transport import MeshSocketError, MeshTransport, open_socket
from companion.mesh.verify import Verifier

__all__ = [
    "LatencyStats",
    "MeshEvent",
    "MeshEventKind",
    "MeshNode",
    "MeshSnapshot",
    "MeshSocketError",
    "MeshStats",
    "NeighbourStatus",
    "PeerStats",
]

log = logging.getLogger(__name__)

MissionClock = Callable[[], float | None]

_LATENCY_SAMPLES = 8192
_EVENT_QUEUE = 1024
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
        peers = [
            None
            if v.index == me.index
            else Neighbour(v.index, v.id, v.mesh_address, s.replay_window)
            for v in config.vehicles
        ]
        self._table = NeighbourTable(peers, time.monotonic())
        others = self._table.others
        self._counters = Counters(latency_samples)
        codec = PacketCodec(s.key, config.fleet.name, len(config.vehicles))
        self._codec = codec
        self.kernel_filtered = False
        """Whether the socket filter (:mod:`.kernel_filter`) is attached."""
        self._verifier = Verifier(codec, peers, s, self._counters, vehicle_id)
        self._transport = MeshTransport(
            [s.multicast] if s.multicast is not None else [p.address for p in others],
            me.index,
            Intake.for_fleet([p.address for p in others], s.multicast is not None, s.rate_hz),
            DelayStage(s.delay_ms, s.jitter_ms, s.seed + me.index),
            self._counters,
            self._process,
        )
        self._period = 1.0 / s.rate_hz
        self._tasks: asyncio.TaskGroup | None = None
        self._watcher: asyncio.Task[None] | None = None
        self._waiters: list[asyncio.Future[None]] = []
        self._events: asyncio.Queue[object] = asyncio.Queue(_EVENT_QUEUE)
        self._closed = False
        self._seq = time.time_ns() // 1000  # µs since the epoch: a restart continues upwards
        self._own: VehicleState | None = None
        self._last_sent_time: float | None = None
        self._last_announce: float | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> MeshNode:
        sock = open_socket(self.address, self.settings.multicast, self.vehicle_id)
        # junk and other fleets' traffic is shed in the kernel, before it fills the buffer
        self.kernel_filtered = attach_filter(sock, PACKET_SIZE, MAGIC, VERSION, self._codec.fleet)
        self._transport.start(sock)
        self._table.start_mono = time.monotonic()
        self._table.start_time = self._clock()
        self._tasks = asyncio.TaskGroup()
        await self._tasks.__aenter__()
        self._watcher = self._tasks.create_task(self._watch(), name=f"mesh-watch-{self.vehicle_id}")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        self._closed = True
        self._transport.close()
        self._wake()
        if self._events.full():
            self._events.get_nowait()
        self._events.put_nowait(_CLOSED)
        if self._tasks is not None:
            tasks, self._tasks = self._tasks, None
            if self._watcher is not None:
                self._watcher.cancel()
            await tasks.__aexit__(None, None, None)

    @property
    def local_address(self) -> tuple[str, int]:
        sock = self._transport.sock
        if sock is None:
            raise RuntimeError("mesh node is not running (use `async with`)")
        return sock.getsockname()[:2]

    # -- sending -----------------------------------------------------------------------------

    def send(self, state: VehicleState, *, force: bool = False) -> bool:
        """Sign and fan out ``state``; never blocks. False when skipped or not encodable.

        Sends at most ``rate_hz`` by the state's mission time (a step less than 0.9 of a period
        after the last one is skipped) unless ``force`` (e.g. right after a mode change).
        """
        if self._transport.sock is None or self._closed:
            raise RuntimeError("mesh node is not running (use `async with`)")
        last = self._last_sent_time
        if not force and last is not None:
            dt = state.mission_time - last
            if 0.0 <= dt < 0.9 * self._period:
                return False
        try:
            data = self._codec.encode(self.index, self._seq, time.time_ns(), state)
        except (OverflowError, struct.error, TypeError, ValueError, IndexError):
            self._counters.send_errors += 1
            return False
        self._seq += 1
        self._last_sent_time = state.mission_time
        self._own = state
        self._transport.send(data)
        return True

    def announce(self, state: VehicleState, pace_s: float) -> bool:
        """Before the start: send a READY/PRIMED announcement (``state.flags``, its stage time
        in ``state.mission_time``) at most ``rate_hz`` by ``pace_s`` (the tick's time)."""
        last = self._last_announce
        if last is not None and 0.0 <= pace_s - last < 0.9 * self._period:
            return False
        self._last_announce = pace_s
        return self.send(state, force=True)

    # -- receiving ---------------------------------------------------------------------------

    def _process(self, data: bytes) -> None:
        """One datagram from the transport: verified, then taken into the table."""
        verdict = self._verifier.verify(data, self._clock)
        if verdict is None:
            return
        peer, pkt, now = verdict
        kind = peer.take(pkt, time.monotonic())
        if kind is not None:
            self._emit(kind, peer, now, self._table.age(peer, now, time.monotonic()))
        if self._waiters:
            self._wake()

    def stage_times(self) -> list[tuple[int | None, int | None]]:
        """Per vehicle (fleet order; own row empty): (READY, PRIMED) fleet µs heard."""
        return self._table.stage_times()

    def clock_offsets(self) -> dict[str, float]:
        """Each heard neighbour's clock offset estimate, s (:mod:`.clockoffset`)."""
        return self._table.clock_offsets()

    @property
    def clock_warnings(self) -> frozenset[str]:
        """Neighbours whose clock offset alone puts their packets outside the window."""
        return self._table.clock_warnings

    # -- loss, events ------------------------------------------------------------------------

    def _update_losses(self) -> float | None:
        now = self._clock()
        lost = self._table.newly_lost(now, time.monotonic(), self.settings.timeout_s)
        for peer, age in lost:
            self._emit(MeshEventKind.LOST, peer, now, age)
        if lost:
            self._wake()
        return now

    def _emit(self, kind: MeshEventKind, peer: Neighbour, now: float | None, age: float) -> None:
        event = MeshEvent(kind, peer.id, peer.index, now, age)
        if self._events.full():
            self._events.get_nowait()
            self._counters.events_dropped += 1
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

    def _peer(self, vehicle_id: str) -> Neighbour | None:
        return self._table.peers[self.config.vehicle(vehicle_id).index]

    def status(self, vehicle_id: str) -> NeighbourStatus:
        peer = self._peer(vehicle_id)
        if peer is None:
            raise ValueError(f"{vehicle_id} is this node's own vehicle")
        return peer.status

    @property
    def lost(self) -> frozenset[str]:
        """Ids of the vehicles currently declared lost."""
        return self._table.lost

    def snapshot(self, own: VehicleState | None = None, until: float | None = None) -> MeshSnapshot:
        """Fleet state for the control law, ages and masks; evaluates losses first.

        ``until`` (lockstep): use each vehicle's newest state stamped no later than this mission
        time, so whether a neighbour's current-tick packet has already arrived cannot change
        what the law sees (docs/lockstep.md, determinism).
        """
        now = self._update_losses()
        own = own if own is not None else self._own
        return self._table.snapshot(now, time.monotonic(), own, until)

    def latest(self, vehicle_id: str) -> MeshPacket | None:
        """The newest accepted packet from a vehicle (None if never heard)."""
        peer = self._peer(vehicle_id)
        return None if peer is None else peer.last

    # -- lockstep ----------------------------------------------------------------------------

    def behind(self, stamp: float) -> tuple[str, ...]:
        """Vehicles not lost nor done whose latest state is older than ``stamp`` (what
        wait_for awaits)."""
        return self._table.behind(stamp)

    async def wait_for(self, stamp: float, timeout: float) -> bool:
        """Wait until every vehicle not lost has sent a state stamped >= ``stamp``.

        Pending vehicles (not heard yet, still within ``timeout_s`` of the start) are waited
        for; lost ones are not, nor ones whose latest state says they are done
        (``HealthFlags.DONE``: landed, disarmed and exiting). Returns False when ``timeout``
        (wall seconds) passed first or the node closed; the caller then computes with what it
        has (docs/lockstep.md).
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

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped at this node's socket (its filter, a full buffer)."""
        return kernel_drops(self._transport.sock)

    def stats(self) -> MeshStats:
        now = self._clock()
        mono = time.monotonic()
        table = self._table
        peers = tuple(
            peer_stats(p, table.age(p, now, mono) if p.last is not None else math.inf)
            for p in table.others
        )
        return self._counters.stats(peers)

    def receive_counters(self) -> dict:
        """The receive path's counters, cheap enough for every telemetry message (no latency
        percentiles, unlike :meth:`stats`): ``datagrams``, ``accepted`` and ``dropped``, the
        non-zero drops per :class:`DropReason` value."""
        c = self._counters
        return {
            "datagrams": c.datagrams,
            "accepted": c.accepted,
            "dropped": {r.value: n for r, n in c.dropped.items() if n},
            "clock_offset_ms": {k: round(1e3 * v, 3) for k, v in self.clock_offsets().items()},
            "clock_warning": sorted(self.clock_warnings),
            "shed": self._transport.intake.counters(),
        }

    def peer_counts(self) -> dict[str, list[int]]:
        """Per other vehicle ``[received, expected]``: packets accepted and the sequence span
        seen since its first (or its restart), the loss's two counts (cheap: no ages)."""
        out = {}
        for p in self._table.others:
            top = p.window.top
            out[p.id] = [p.received, 0 if top is None else top - p.first_seq + 1]
        return out

    def latency_samples(self) -> np.ndarray:
        """The latencies kept (ms, oldest first once the ring has wrapped); a copy."""
        return self._counters.latency_samples()

    def reset_latency(self) -> None:
        """Forget latency samples (a benchmark's warm-up)."""
        self._counters.reset_latency()
