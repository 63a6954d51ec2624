"""The byte formats the fuzz harnesses read, and their encoders (for the seed corpus).

A fuzz input is a sequence of records; each starts with an op byte (its value modulo the op
count picks the op) and a truncated last record is ignored. The formats are plain so that the
seeds can be written with the project's own encoders and pymavlink, and so that the fuzzer's
mutations of a seed stay meaningful (a mutated payload is re-framed with a valid CRC by
:func:`frame`, so it reaches the handlers instead of dying at the checksum).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

MAX_RECORDS = 64
"""Records read per input at most (bounds one input's run time)."""

# -- MAVLink inputs (companion receive path, bridge receiver) -----------------------------------

RAW, FRAME, WAIT, FRAME_ANY = range(4)
SIGN_NONE, SIGN_KEY, SIGN_WRONG = range(3)
FOREIGN_SYSTEM = 0x04
"""flags bit: the frame comes from another system id than the expected peer."""
OTHER_COMPONENT = 0x08
"""flags bit: the frame comes from another component id than the expected peer."""
ALL_IDS = tuple(sorted(mavlink.mavlink_map))


@dataclass(frozen=True)
class Datagram:
    """One datagram to deliver (already framed bytes)."""

    data: bytes
    framed: bool
    """Built by :func:`frame` (valid CRC); False for raw fuzz bytes."""
    msgid: int = -1
    signing: int = SIGN_NONE
    foreign: bool = False
    other_component: bool = False


@dataclass(frozen=True)
class Wait:
    """Let time pass: ``n`` bridge ticks, or ``n`` ms of autopilot time."""

    n: int


def frame(
    mav: mavlink.MAVLink, msgid: int, payload: bytes, sysid: int, compid: int, key: bytes | None
) -> bytes:
    """A MAVLink 2 frame of ``msgid`` carrying ``payload`` (cut to the message's size), framed
    and signed by pymavlink (``key`` None: unsigned)."""
    cls = mavlink.mavlink_map[msgid]
    mav.srcSystem, mav.srcComponent = sysid, compid
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = key is not None
    msg = mavlink.MAVLink_message(msgid, cls.msgname)
    data = bytes(payload[: cls.unpacker.size]) or b"\0"
    out = msg._pack(mav, cls.crc_extra, data)
    mav.seq = (mav.seq + 1) % 256
    return out


def payload_of(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
    """The payload bytes of a pymavlink message (for seeds: a real message, as a FRAME op)."""
    mav.signing.sign_outgoing = False
    buf = msg.pack(mav)
    return buf[10 : 10 + buf[1]]


class MavlinkReader:
    """Turns a fuzz input into :class:`Datagram` / :class:`Wait` items for one peer."""

    def __init__(self, targets: tuple[int, ...], sysid: int, compid: int, key: bytes) -> None:
        self.targets = targets
        self.sysid, self.compid, self.key = sysid, compid, key
        self.wrong_key = bytes(b ^ 0x5A for b in key)
        self.mav = mavlink.MAVLink(None)

    def items(self, data: bytes, timestamp: int) -> Iterator[Datagram | Wait]:
        self.mav.signing.timestamp = timestamp
        pos = 0
        for _ in range(MAX_RECORDS):
            if pos >= len(data):
                return
            op = data[pos] % 4
            pos += 1
            if op == WAIT:
                if pos >= len(data):
                    return
                yield Wait(data[pos])
                pos += 1
                continue
            if op == RAW:
                if pos >= len(data):
                    return
                n = data[pos]
                yield Datagram(bytes(data[pos + 1 : pos + 1 + n]), framed=False)
                pos += 1 + n
                continue
            head = 3 if op == FRAME else 4
            if pos + head > len(data):
                return
            if op == FRAME:
                msgid = self.targets[data[pos] % len(self.targets)]
            else:
                msgid = ALL_IDS[struct.unpack_from("<H", data, pos)[0] % len(ALL_IDS)]
            flags, n = data[pos + head - 2], data[pos + head - 1]
            payload = data[pos + head : pos + head + n]
            pos += head + n
            yield self._framed(msgid, flags, payload)

    def _framed(self, msgid: int, flags: int, payload: bytes) -> Datagram:
        signing = (flags & 3) % 3
        key = {SIGN_NONE: None, SIGN_KEY: self.key, SIGN_WRONG: self.wrong_key}[signing]
        foreign = bool(flags & FOREIGN_SYSTEM)
        other = bool(flags & OTHER_COMPONENT)
        sysid = (self.sysid % 255) + 1 if foreign else self.sysid
        compid = (self.compid % 255) + 1 if other else self.compid
        data = frame(self.mav, msgid, payload, sysid, compid, key)
        return Datagram(data, True, msgid, signing, foreign, other)


def encode_frame(
    targets: tuple[int, ...], msg: mavlink.MAVLink_message, flags: int = SIGN_NONE
) -> bytes:
    """A FRAME record of a real pymavlink message (seeds)."""
    payload = payload_of(msg, mavlink.MAVLink(None))
    return bytes([FRAME, targets.index(msg.get_msgId()), flags, len(payload)]) + payload


def encode_raw(data: bytes) -> bytes:
    if len(data) > 255:
        raise ValueError("a RAW record holds at most 255 bytes")
    return bytes([RAW, len(data)]) + data


def encode_wait(n: int) -> bytes:
    return bytes([WAIT, n])


# -- mesh inputs -------------------------------------------------------------------------------

MESH_RAW, MESH_SIGNED, MESH_CLOCK, MESH_SNAPSHOT = range(4)


def mesh_records(data: bytes, body_size: int) -> Iterator[tuple[int, bytes]]:
    """(op, argument) records: RAW len+bytes, SIGNED ``body_size`` bytes (tagged by the
    harness with the fleet key), CLOCK an f64 mission time, SNAPSHOT an f64 ``until``."""
    pos = 0
    for _ in range(MAX_RECORDS):
        if pos >= len(data):
            return
        op = data[pos] % 4
        pos += 1
        if op == MESH_RAW:
            if pos >= len(data):
                return
            n = data[pos]
            arg, pos = data[pos + 1 : pos + 1 + n], pos + 1 + n
        else:
            n = body_size if op == MESH_SIGNED else 8
            if pos + n > len(data):
                return
            arg, pos = data[pos : pos + n], pos + n
        yield op, bytes(arg)
