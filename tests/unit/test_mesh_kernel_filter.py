"""The mesh socket's kernel filter (companion/mesh/kernel_filter.py), on real UDP sockets."""

from __future__ import annotations

import os
import socket
import time

import pytest

from companion.mesh.kernel_filter import attach, kernel_drops, program
from companion.mesh.packet import MAGIC, PACKET_SIZE, VERSION, PacketCodec, VehicleState

KEY = bytes(range(32))


@pytest.fixture
def receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    yield sock
    sock.close()


def _drain(sock: socket.socket, wait_s: float = 0.2) -> list[bytes]:
    time.sleep(wait_s)
    out = []
    while True:
        try:
            out.append(sock.recv(4096))
        except BlockingIOError:
            return out


def _packet(fleet: str) -> bytes:
    codec = PacketCodec(KEY, fleet, 4)
    state = VehicleState(1.0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 0.0, 0.0, (0, 0, 0, 0), 0)
    return codec.encode(1, 7, time.time_ns(), state)


def test_only_this_fleets_packets_of_the_right_shape_are_queued(receiver):
    fleet = PacketCodec(KEY, "paper", 4).fleet
    assert attach(receiver, PACKET_SIZE, MAGIC, VERSION, fleet)
    genuine = _packet("paper")
    junk = [
        os.urandom(PACKET_SIZE),  # right size, no magic
        b"QF" + os.urandom(94),  # magic, wrong size (the flood test's forgery)
        genuine[:-1],  # cut short
        genuine + b"\x00",  # one byte long
        _packet("another-fleet"),  # a well-formed packet of another fleet
        b"QF" + bytes([VERSION + 1]) + genuine[3:],  # a future version
        b"",
    ]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        before = kernel_drops(receiver)
        for data in [*junk, genuine, *junk, genuine]:
            sender.sendto(data, receiver.getsockname())
        got = _drain(receiver)
    finally:
        sender.close()
    assert got == [genuine, genuine]
    after = kernel_drops(receiver)
    assert before is not None and after - before == 2 * len(junk)


def test_without_the_filter_everything_is_queued(receiver):
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for n in (1, 96, PACKET_SIZE):
            sender.sendto(b"x" * n, receiver.getsockname())
        assert sorted(len(d) for d in _drain(receiver)) == [1, 96, PACKET_SIZE]
    finally:
        sender.close()


def test_every_comparison_jumps_to_the_drop():
    code = program(PACKET_SIZE, MAGIC, VERSION, 0x12345678)
    drop = len(code) - 1
    assert code[-1] == (0x06, 0, 0, 0) and code[-2][3] == 0xFFFFFFFF
    for i, (op, jt, jf, _k) in enumerate(code):
        if op == 0x15:
            assert jt == 0 and i + 1 + jf == drop
