"""The mesh packet: one vehicle's state, signed with the fleet key, in 100 bytes.

Layout, version 1, network byte order (``struct`` format ``!2sBBIHHQdQ12f`` + 16-byte tag)::

    offset size  field
         0    2  magic          b"QF"
         2    1  version        1
         3    1  kind           1 = vehicle state (the only kind so far)
         4    4  fleet          u32: first 4 bytes of SHA-256(b"quadfleet-fleet:" + fleet name)
         8    2  sender         u16: the sender's index in the fleet file
        10    2  flags          u16: :class:`HealthFlags`
        12    8  seq            u64: per-sender sequence (starts at the sender's wall clock in µs)
        20    8  mission_time   f64: sender's mission time, s (simulation time under lockstep)
        28    8  wall_ns        u64: sender's time.time_ns() at encoding (one-way latency)
        36   12  position       3 x f32: world ENU, m
        48   12  velocity       3 x f32: world ENU, m/s
        60    4  yaw            f32: rad (ENU, about up)
        64    4  yaw_rate       f32: rad/s
        68   16  command        4 x f32: last command [ax, ay, az, yaw''] (m/s², rad/s²)
        84   16  tag            HMAC-SHA256(fleet key, bytes 0..83), first 16 bytes
       100                      total

State travels as float32: the autopilot reports it in float32 already (MAVLink
LOCAL_POSITION_NED), and 7 significant digits are 0.1 mm at 1 km. Mission time stays float64 so
that lockstep stamps (``time_boot_ms / 1000``) compare exactly. The tag is truncated to 128 bits
(RFC 2104 §5 allows truncation to half the hash output, and a forger still needs 2^128 tries).

Decoding never raises on bad input: it returns a :class:`DropReason`, which the node counts.
The checks that need receiver state (replay window, timestamps) live in the node.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntFlag, StrEnum

MAGIC = b"QF"
VERSION = 1
KIND_STATE = 1
TAG_SIZE = 16

_BODY = struct.Struct("!2sBBIHHQdQ12f")
BODY_SIZE = _BODY.size
PACKET_SIZE = BODY_SIZE + TAG_SIZE
_HEADER = struct.Struct("!2sBBIH")  # magic .. sender: checked before the tag is computed
_U64 = 1 << 64


class HealthFlags(IntFlag):
    """Mode and health bits a vehicle broadcasts with its state (u16 on the wire)."""

    ARMED = 1 << 0
    OFFBOARD = 1 << 1
    LANDED = 1 << 2
    FAILSAFE = 1 << 3
    LOST_LEADER = 1 << 4
    """The sender is degraded: it lost a vehicle its control law depends on."""
    HOLDING = 1 << 5
    LANDING = 1 << 6
    ESTIMATE_BAD = 1 << 7
    """The sender's own position estimate is not trustworthy."""
    MISSION_ACTIVE = 1 << 8
    READY = 1 << 9
    """Before the start: the sender is ready (set up, streaming, in OFFBOARD, disarmed) and
    ``mission_time`` carries the fleet time (Unix s) it became ready (docs/mesh.md)."""
    PRIMED = 1 << 10
    """Before the start: the sender is armed and ``mission_time`` carries the fleet time (Unix
    s) it armed; the fleet starts at the latest of these plus ``[link] start_lead_s``."""
    DONE = 1 << 11
    """The sender's flight is over: landed and disarmed after its landing or a hand-over to the
    autopilot, it will not fly again and exits. Lockstep neighbours stop waiting for it."""


STAGE_FLAGS = HealthFlags.READY | HealthFlags.PRIMED
"""A packet with either bit is a start-agreement announcement, not a mission-time state."""


NO_FLAGS = HealthFlags(0)


class DropReason(StrEnum):
    """Why a datagram was not accepted; each has its own counter in the node's statistics."""

    SIZE = "size"
    """Not exactly PACKET_SIZE bytes (truncated, padded, oversize, missing tag)."""
    MAGIC = "magic"
    """Does not start with the quadfleet magic: not a mesh packet at all."""
    VERSION = "version"
    """A packet version this build does not speak."""
    KIND = "kind"
    """A packet kind this build does not know."""
    FLEET = "fleet"
    """Another fleet's packet (different fleet-name hash)."""
    SENDER = "sender"
    """Sender index outside this fleet."""
    TAG = "tag"
    """Authentication tag does not match: forged, corrupted, zeroed or another key."""
    OWN = "own"
    """This vehicle's own packet (multicast loops back to the sender)."""
    VALUE = "value"
    """NaN or infinite time or state: the sender has no usable state."""
    REPLAY = "replay"
    """Sequence number already accepted from that sender."""
    WINDOW = "window"
    """Sequence number older than the replay window."""
    STALE = "stale"
    """Mission time older than the receiver's clock by more than ``stale_after_s``."""
    FUTURE = "future"
    """Mission time ahead of the receiver's clock by more than ``future_tolerance_s``."""


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What a vehicle broadcasts each control step (the input of :meth:`PacketCodec.encode`)."""

    mission_time: float
    """Mission time of the state, s (the tick's time under lockstep)."""
    position: Sequence[float]
    """World ENU position (3), m."""
    velocity: Sequence[float]
    """World ENU velocity (3), m/s."""
    yaw: float
    """ENU yaw, rad."""
    yaw_rate: float
    """Yaw rate, rad/s."""
    command: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
    """Last command [ax, ay, az, yaw''] — the neighbours' feed-forward acceleration."""
    flags: HealthFlags = NO_FLAGS
    """Mode and health bits."""


@dataclass(frozen=True, slots=True)
class MeshPacket:
    """A verified packet (tag, fleet and sender checked; values finite)."""

    sender: int
    """Sender's index in the fleet file."""
    seq: int
    """Sender's sequence number."""
    mission_time: float
    """Sender's mission time of the state, s."""
    wall_ns: int
    """Sender's wall clock at encoding, ns since the epoch."""
    position: tuple[float, float, float]
    """World ENU, m."""
    velocity: tuple[float, float, float]
    """World ENU, m/s."""
    yaw: float
    """rad."""
    yaw_rate: float
    """rad/s."""
    command: tuple[float, float, float, float]
    """[ax, ay, az, yaw''] the sender last commanded."""
    flags: HealthFlags
    """Sender's mode and health bits."""


def fleet_hash(fleet_name: str) -> int:
    """32-bit fleet identifier: cheap rejection of another fleet's traffic before the HMAC."""
    digest = hashlib.sha256(b"quadfleet-fleet:" + fleet_name.encode()).digest()
    return int.from_bytes(digest[:4], "big")


class PacketCodec:
    """Encodes and verifies packets of one fleet; holds the keyed HMAC state, nothing else."""

    def __init__(self, key: bytes, fleet_name: str, n_vehicles: int) -> None:
        if len(key) < 16:
            raise ValueError("mesh key must be at least 16 bytes")
        if not 0 < n_vehicles <= 0xFFFF:
            raise ValueError(f"fleet size {n_vehicles} does not fit the u16 sender field")
        self._mac = hmac.new(key, digestmod=hashlib.sha256)  # copied per packet (no re-keying)
        self.fleet = fleet_hash(fleet_name)
        self.n_vehicles = n_vehicles
        self._buf = bytearray(PACKET_SIZE)
        self._view = memoryview(self._buf)

    def tag(self, body: bytes | memoryview) -> bytes:
        mac = self._mac.copy()
        mac.update(body)
        return mac.digest()[:TAG_SIZE]

    def encode(self, sender: int, seq: int, wall_ns: int, state: VehicleState) -> bytes:
        p, v, c = state.position, state.velocity, state.command
        _BODY.pack_into(
            self._buf,
            0,
            MAGIC,
            VERSION,
            KIND_STATE,
            self.fleet,
            sender,
            int(state.flags) & 0xFFFF,
            seq % _U64,
            state.mission_time,
            wall_ns % _U64,
            p[0], p[1], p[2],
            v[0], v[1], v[2],
            state.yaw,
            state.yaw_rate,
            c[0], c[1], c[2], c[3],
        )  # fmt: skip
        self._buf[BODY_SIZE:] = self.tag(self._view[:BODY_SIZE])
        return bytes(self._buf)

    def decode(self, data: bytes) -> MeshPacket | DropReason:
        """Stateless verification; order: cheap checks first, the HMAC before trusting values."""
        if len(data) != PACKET_SIZE:
            return DropReason.SIZE
        magic, version, kind, fleet, sender = _HEADER.unpack_from(data)
        if magic != MAGIC:
            return DropReason.MAGIC
        if version != VERSION:
            return DropReason.VERSION
        if kind != KIND_STATE:
            return DropReason.KIND
        if fleet != self.fleet:
            return DropReason.FLEET
        if sender >= self.n_vehicles:
            return DropReason.SENDER
        view = memoryview(data)
        if not hmac.compare_digest(self.tag(view[:BODY_SIZE]), view[BODY_SIZE:]):
            return DropReason.TAG
        f = _BODY.unpack_from(data)
        # f32 values summed in f64 cannot overflow, so one isfinite covers NaN and inf in all.
        if not (math.isfinite(f[7]) and math.isfinite(sum(f[9:]))):
            return DropReason.VALUE
        return MeshPacket(
            sender,
            f[6],
            f[7],
            f[8],
            (f[9], f[10], f[11]),
            (f[12], f[13], f[14]),
            f[15],
            f[16],
            (f[17], f[18], f[19], f[20]),
            HealthFlags(f[5]),
        )
