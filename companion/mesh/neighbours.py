"""The neighbour table: what this node holds of every other vehicle, and what it tells the law.

One :class:`Neighbour` per other vehicle (fleet-file order): its latest and previous accepted
state, its replay window, its status (pending, alive, lost) and its start-agreement
announcements. Ages use the receiver's mission clock when there is one, and fall back to the
monotonic time since the last packet before the mission starts (see :mod:`companion.mesh.node`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion.control.formation_containment import FleetState
from companion.mesh.clockoffset import OffsetEstimator
from companion.mesh.packet import HealthFlags, MeshPacket, VehicleState
from companion.mesh.replay import ReplayWindow

STAMP_EPS = 1e-9  # stamps are computed the same way on both ends; this only absorbs rounding
_DONE = int(HealthFlags.DONE)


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


class Neighbour:
    """One other vehicle as this node holds it."""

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

    def commit(self, seq: int) -> None:
        """Accept ``seq`` into the replay window (the first one starts the loss count)."""
        if self.window.top is None:
            self.first_seq = seq
        self.window.commit(seq)
        self.received += 1

    def restart(self, seq: int) -> None:
        """The sender restarted with a lower sequence: a fresh window and loss count."""
        self.window.reset(seq)
        self.first_seq, self.received = seq, 0
        self.restarts += 1
        self.received += 1

    def take(self, pkt: MeshPacket, mono: float) -> MeshEventKind | None:
        """Hold an accepted state (unless older than the one held); the status change, if any."""
        if self.last is None or pkt.mission_time >= self.last.mission_time:
            if self.last is not None and pkt.mission_time > self.last.mission_time:
                self.previous = self.last
            self.last = pkt
            self.last_mono = mono
        if self.status is NeighbourStatus.ALIVE:
            return None
        pending = self.status is NeighbourStatus.PENDING
        kind = MeshEventKind.HEARD if pending else MeshEventKind.RECOVERED
        self.status = NeighbourStatus.ALIVE
        return kind


class NeighbourTable:
    """Every vehicle of the fleet in fleet order; the own row is None."""

    def __init__(self, peers: list[Neighbour | None], start_mono: float) -> None:
        self.peers = peers
        self.others = [p for p in peers if p is not None]
        self.start_time: float | None = None
        """Mission time the node started at (ages of never-heard vehicles count from it)."""
        self.start_mono = start_mono

    def age(self, peer: Neighbour, now: float | None, mono: float) -> float:
        last = peer.last
        if now is not None:
            if last is not None:
                return max(0.0, now - last.mission_time)
            if self.start_time is None:
                self.start_time = now
            return max(0.0, now - self.start_time)
        # before the start, announcements (counted in received) keep a neighbour from being lost
        heard = last is not None or peer.received > 0
        return mono - (peer.last_mono if heard else self.start_mono)

    def newly_lost(self, now: float | None, mono: float, timeout: float) -> list[tuple]:
        """Mark vehicles silent for more than ``timeout`` lost: [(neighbour, age)] just lost."""
        out = []
        for peer in self.others:
            if peer.status is NeighbourStatus.LOST:
                continue
            age = self.age(peer, now, mono)
            if age > timeout:
                peer.status = NeighbourStatus.LOST
                out.append((peer, age if peer.last else math.inf))
        return out

    @property
    def lost(self) -> frozenset[str]:
        return frozenset(p.id for p in self.others if p.status is NeighbourStatus.LOST)

    def behind(self, stamp: float) -> tuple[str, ...]:
        """Vehicles not lost whose latest state is older than ``stamp``; one that said it is
        done (``HealthFlags.DONE``) is not awaited: it is about to exit, not late."""
        out = []
        for peer in self.others:
            if peer.status is NeighbourStatus.LOST:
                continue
            if peer.last is not None and int(peer.last.flags) & _DONE:
                continue
            if peer.last is None or peer.last.mission_time < stamp - STAMP_EPS:
                out.append(peer.id)
        return tuple(out)

    def stage_times(self) -> list[tuple[int | None, int | None]]:
        return [(None, None) if p is None else (p.ready_us, p.primed_us) for p in self.peers]

    def clock_offsets(self) -> dict[str, float]:
        return {p.id: p.clock.offset_s for p in self.others if p.clock.samples}

    @property
    def clock_warnings(self) -> frozenset[str]:
        return frozenset(p.id for p in self.others if p.clock_warned)

    def _held(self, peer: Neighbour, until: float | None) -> MeshPacket | None:
        """The state a tick uses: under lockstep the newest stamped no later than ``until``."""
        p = peer.last
        if (
            until is not None
            and p is not None
            and p.mission_time > until + STAMP_EPS
            and peer.previous is not None
        ):
            p = peer.previous
        return p

    def snapshot(
        self, now: float | None, mono: float, own: VehicleState | None, until: float | None
    ) -> MeshSnapshot:
        """The law's view of the fleet (see :meth:`companion.mesh.node.MeshNode.snapshot`)."""
        n = len(self.peers)
        pos, vel, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 4))
        yaw, yaw_rate = np.zeros(n), np.zeros(n)
        ages = np.full(n, math.inf)
        known = np.zeros(n, dtype=bool)
        lost = np.zeros(n, dtype=bool)
        flags = [HealthFlags(0)] * n
        for k, peer in enumerate(self.peers):
            if peer is None:
                if own is not None:
                    pos[k], vel[k] = own.position, own.velocity
                    yaw[k], yaw_rate[k], acc[k] = own.yaw, own.yaw_rate, own.command
                    flags[k] = own.flags
                ages[k] = 0.0
                known[k] = True
                continue
            lost[k] = peer.status is NeighbourStatus.LOST
            p = self._held(peer, until)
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
            if p is peer.last or now is None:
                ages[k] = self.age(peer, now, mono)
            else:
                ages[k] = max(0.0, now - p.mission_time)
            known[k] = True
        return MeshSnapshot(
            now, FleetState(pos, vel, yaw, yaw_rate, acc), ages, known, lost, tuple(flags)
        )
