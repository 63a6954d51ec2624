"""Verification and anti-replay: which received datagram becomes a neighbour's state.

A datagram is decoded and its signature checked (:class:`.packet.PacketCodec`), its sequence
number checked against the sender's replay window (:mod:`.replay`), its wall-clock stamp fed to
the sender's clock-offset estimate (:mod:`.clockoffset`) and its mission time checked against
the receiver's mission clock (stale, future). Every refusal is counted by reason. A sender whose
sequence goes back with a newer mission time restarted: its window starts over.
"""

from __future__ import annotations

import logging
import time

from companion.mesh.clockoffset import outside_window
from companion.mesh.neighbours import Neighbour, NeighbourStatus
from companion.mesh.packet import STAGE_FLAGS, DropReason, HealthFlags, MeshPacket, PacketCodec
from companion.mesh.settings import MeshSettings
from companion.mesh.stats import Counters
from companion.start import from_wire

log = logging.getLogger(__name__)

OFFSET_MIN_SAMPLES = 20  # a few early, slow packets must not raise a false clock warning


class Verifier:
    """Admits a datagram into the table's replay windows, or counts why not."""

    def __init__(
        self,
        codec: PacketCodec,
        peers: list[Neighbour | None],
        settings: MeshSettings,
        counters: Counters,
        vehicle_id: str,
    ) -> None:
        self._codec = codec
        self._peers = peers
        self._settings = settings
        self._counters = counters
        self._vehicle_id = vehicle_id

    def _drop(self, why: DropReason) -> None:
        self._counters.dropped[why] += 1

    def verify(self, data: bytes, clock) -> tuple[Neighbour, MeshPacket, float | None] | None:
        """The sender, the state and the mission time it was accepted at; None if dropped
        (or a start announcement, which is taken here). ``clock``: the mission clock."""
        self._counters.datagrams += 1
        pkt = self._codec.decode(data)
        if isinstance(pkt, DropReason):
            self._drop(pkt)
            return None
        peer = self._peers[pkt.sender]
        if peer is None:
            self._drop(DropReason.OWN)
            return None
        why = peer.window.check(pkt.seq)
        if why is DropReason.REPLAY:
            self._drop(why)
            return None
        self._clock_sample(peer, pkt)
        if pkt.flags & STAGE_FLAGS:
            self._stage(peer, pkt, why)
            return None
        now = clock()
        if now is not None and not self._fresh(pkt, now):
            return None
        if why is DropReason.WINDOW:
            # Below the window yet newer than anything it sent: the sender restarted with a
            # lower sequence. A replay cannot pass here, its mission time is not newer.
            if peer.last is None or not pkt.mission_time > peer.last.mission_time:
                self._drop(why)
                return None
            peer.restart(pkt.seq)
        else:
            peer.commit(pkt.seq)
        self._counters.accepted += 1
        self._counters.latency((time.time_ns() - pkt.wall_ns) * 1e-6)
        return peer, pkt, now

    def _fresh(self, pkt: MeshPacket, now: float) -> bool:
        if pkt.mission_time < now - self._settings.stale_after_s:
            self._drop(DropReason.STALE)
            return False
        if pkt.mission_time > now + self._settings.future_tolerance_s:
            self._drop(DropReason.FUTURE)
            return False
        return True

    def _stage(self, peer: Neighbour, pkt: MeshPacket, why: DropReason | None) -> None:
        """A start-agreement announcement: its stamp is a fleet time, not a mission time, so
        it skips the freshness checks and never becomes the peer's state."""
        if why is DropReason.WINDOW:
            self._drop(why)
            return
        peer.commit(pkt.seq)
        self._counters.accepted += 1
        peer.last_mono = time.monotonic()
        if peer.status is NeighbourStatus.LOST:  # silent before it could send: not lost now
            peer.status = NeighbourStatus.PENDING
        if pkt.flags & HealthFlags.PRIMED:
            peer.primed_us = from_wire(pkt.mission_time)
        elif pkt.flags & HealthFlags.READY:
            peer.ready_us = from_wire(pkt.mission_time)

    def _clock_sample(self, peer: Neighbour, pkt: MeshPacket) -> None:
        """Feed the sender's clock offset estimate; one warning line when it leaves the
        freshness window (its packets would all be dropped) and again if it comes back."""
        peer.clock.add(time.time_ns(), pkt.wall_ns)
        if peer.clock.samples < OFFSET_MIN_SAMPLES:
            return
        s = self._settings
        offset = peer.clock.offset_s
        bad = outside_window(offset, s.stale_after_s, s.future_tolerance_s)
        if bad and not peer.clock_warned:
            log.warning(
                "mesh: %s's clock is %+.3f s from %s's, outside the freshness window "
                "(+%g / -%g s): its packets are dropped; check NTP/chrony/PTP on both",
                peer.id,
                -offset,
                self._vehicle_id,
                s.stale_after_s,
                s.future_tolerance_s,
            )
        elif peer.clock_warned and not bad:
            log.warning("mesh: %s's clock is back within the freshness window", peer.id)
        peer.clock_warned = bad
