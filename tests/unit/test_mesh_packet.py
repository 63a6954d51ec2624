"""The mesh codec and replay window: round trips, every corruption refused with its reason."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mesh.packet import (
    BODY_SIZE,
    PACKET_SIZE,
    DropReason,
    HealthFlags,
    MeshPacket,
    PacketCodec,
    VehicleState,
)
from companion.mesh.replay import ReplayWindow

KEY = bytes(range(32))
FLEET = "codec-test"


def _codec(key: bytes = KEY, fleet: str = FLEET, n: int = 8) -> PacketCodec:
    return PacketCodec(key, fleet, n)


def _state(t: float = 1.25) -> VehicleState:
    return VehicleState(
        t, (1.0, -2.0, 3.5), (0.25, 0.5, -0.75), 0.5, -0.125, (0.1, 0.2, 0.3, 0.4),
        HealthFlags.ARMED | HealthFlags.OFFBOARD,
    )  # fmt: skip


def _f32(x: float) -> float:
    return struct.unpack("!f", struct.pack("!f", x))[0]


def test_layout_is_100_bytes() -> None:
    assert BODY_SIZE == 84
    assert PACKET_SIZE == 100
    data = _codec().encode(3, 7, 99, _state())
    assert len(data) == PACKET_SIZE
    assert data[:4] == b"QF\x01\x01"
    assert struct.unpack_from("!HHQ", data, 8) == (3, 3, 7)


f32s = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=300, deadline=None)
@given(
    sender=st.integers(0, 7),
    seq=st.integers(0, 2**64 - 1),
    wall=st.integers(0, 2**64 - 1),
    t=st.floats(allow_nan=False, allow_infinity=False),
    vec=st.lists(f32s, min_size=12, max_size=12),
    flags=st.integers(0, 0xFFFF),
)
def test_round_trip(sender, seq, wall, t, vec, flags) -> None:
    codec = _codec()
    state = VehicleState(t, vec[0:3], vec[3:6], vec[6], vec[7], vec[8:12], HealthFlags(flags))
    pkt = codec.decode(codec.encode(sender, seq, wall, state))
    assert isinstance(pkt, MeshPacket)
    assert (pkt.sender, pkt.seq, pkt.wall_ns, pkt.mission_time) == (sender, seq, wall, t)
    assert pkt.position == tuple(vec[0:3])
    assert pkt.velocity == tuple(vec[3:6])
    assert (pkt.yaw, pkt.yaw_rate) == (vec[6], vec[7])
    assert pkt.command == tuple(vec[8:12])
    assert int(pkt.flags) == flags


def test_state_is_rounded_to_float32() -> None:
    codec = _codec()
    state = VehicleState(0.1, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), math.pi, 0.0)
    pkt = codec.decode(codec.encode(0, 0, 0, state))
    assert isinstance(pkt, MeshPacket)
    assert pkt.mission_time == 0.1  # float64 on the wire
    assert pkt.position == (_f32(0.1), _f32(0.2), _f32(0.3))
    assert pkt.yaw == _f32(math.pi)


@settings(max_examples=400, deadline=None)
@given(bit=st.integers(0, PACKET_SIZE * 8 - 1))
def test_any_single_bit_flip_is_rejected(bit: int) -> None:
    codec = _codec()
    data = bytearray(codec.encode(2, 1234, 5678, _state()))
    data[bit // 8] ^= 1 << (bit % 8)
    assert isinstance(codec.decode(bytes(data)), DropReason)


def _resign(codec: PacketCodec, body: bytes) -> bytes:
    return body + codec.tag(body)


def _nan_state(c: PacketCodec) -> bytes:
    return c.encode(2, 1, 1, VehicleState(1.0, (math.nan, 0, 0), (0, 0, 0), 0, 0))


OTHER_KEY = PacketCodec(b"x" * 32, FLEET, 8)
OTHER_FLEET = PacketCodec(KEY, "other", 8)
BIGGER = PacketCodec(KEY, FLEET, 9)


@pytest.mark.parametrize(
    ("name", "mutate", "reason"),
    [
        ("truncated", lambda c, d: d[:60], DropReason.SIZE),
        ("no tag (unsigned)", lambda c, d: d[:BODY_SIZE], DropReason.SIZE),
        ("padded", lambda c, d: d + b"\0", DropReason.SIZE),
        ("empty", lambda c, d: b"", DropReason.SIZE),
        ("zero tag", lambda c, d: d[:BODY_SIZE] + bytes(16), DropReason.TAG),
        ("random tag", lambda c, d: d[:BODY_SIZE] + bytes(range(16)), DropReason.TAG),
        ("other key", lambda c, d: OTHER_KEY.encode(2, 1, 1, _state()), DropReason.TAG),
        ("other fleet", lambda c, d: OTHER_FLEET.encode(2, 1, 1, _state()), DropReason.FLEET),
        ("not ours", lambda c, d: b"GET / HTTP/1.1\r\n" + bytes(84), DropReason.MAGIC),
        ("version 2", lambda c, d: _resign(c, d[:2] + b"\x02" + d[3:84]), DropReason.VERSION),
        ("kind 9", lambda c, d: _resign(c, d[:3] + b"\x09" + d[4:84]), DropReason.KIND),
        ("sender 8 of 8", lambda c, d: BIGGER.encode(8, 1, 1, _state()), DropReason.SENDER),
        ("NaN state", lambda c, d: _nan_state(c), DropReason.VALUE),
        ("inf time", lambda c, d: c.encode(2, 1, 1, _state(math.inf)), DropReason.VALUE),
    ],
)  # fmt: skip
def test_each_bad_packet_has_its_reason(name, mutate, reason) -> None:
    codec = _codec()
    good = codec.encode(2, 1, 1, _state())
    assert isinstance(codec.decode(good), MeshPacket)
    assert codec.decode(mutate(codec, good)) is reason, name


def test_unencodable_state_raises_for_the_node_to_count() -> None:
    with pytest.raises(OverflowError):
        _codec().encode(0, 0, 0, VehicleState(0.0, (1e39, 0, 0), (0, 0, 0), 0, 0))


def test_short_keys_are_refused() -> None:
    with pytest.raises(ValueError, match="16 bytes"):
        PacketCodec(b"short", FLEET, 3)


# -- replay window ---------------------------------------------------------------------------


def test_window_in_order_replay_reorder_and_too_old() -> None:
    w = ReplayWindow(8)
    for seq in (100, 101, 103):
        assert w.check(seq) is None
        w.commit(seq)
    assert w.check(101) is DropReason.REPLAY
    assert w.check(102) is None  # late but inside the window
    w.commit(102)
    assert w.check(102) is DropReason.REPLAY
    assert w.check(96) is None  # 103 - 7: the window's oldest slot
    assert w.check(95) is DropReason.WINDOW
    w.commit(1000)  # a jump clears the window
    assert w.check(999) is None
    assert w.check(1000) is DropReason.REPLAY
    assert w.check(992) is DropReason.WINDOW


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 200), max_size=300), st.integers(1, 70))
def test_window_matches_a_reference_model(seqs: list[int], size: int) -> None:
    w = ReplayWindow(size)
    seen: set[int] = set()
    for seq in seqs:
        top = max(seen) if seen else None
        if top is not None and seq <= top - size:
            expected = DropReason.WINDOW
        elif seq in seen:
            expected = DropReason.REPLAY
        else:
            expected = None
        assert w.check(seq) is expected
        if expected is None:
            w.commit(seq)
            seen.add(seq)
