"""Fuzz the mesh receive path: packet decode and verify, then the node's replay window,
timestamp checks and neighbour table (``MeshNode._process``, no socket).

A bug is: any exception; a datagram the codec rejects changing the neighbour table; the
counters not adding up (every datagram accepted or dropped for one reason); an accepted state
outside the receiver's stale/future window; a non-finite value or NaN age in a snapshot.
SIGNED records carry a packet body the harness tags with the fleet key, so forged-but-valid
packets with any field values reach the checks after the HMAC.
"""

from __future__ import annotations

import math
import struct
import sys

import atheris

from tests.fuzz import ops, runner

with atheris.instrument_imports(include=runner.INSTRUMENTED):
    import numpy as np

    from companion.config import parse_fleet_config
    from companion.mesh.node import MeshNode
    from companion.mesh.packet import BODY_SIZE, DropReason, PacketCodec

KEY_HEX = "a1" * 32
FLEET = {
    "fleet": {"name": "fuzz", "safety_distance_m": 0.2},
    "controller": {"rate_hz": 50.0},
    "mesh": {"key": KEY_HEX},
    "mission": {
        "duration_s": 10.0,
        "formations": [{"name": "ring", "start_s": 0.0, "shape": "polygon", "radius_m": 1.0}],
    },
    "vehicles": [
        {"id": "L1", "role": "leader", "initial": [0.0, 0.0, 0.0, 0.0], "mesh": "127.0.0.1:47001"},
        {"id": "L2", "role": "leader", "initial": [1.0, 0.0, 0.0, 0.0], "mesh": "127.0.0.1:47002"},
        {
            "id": "F1",
            "role": "follower",
            "neighbours": ["L1", "L2"],
            "initial": [0.0, -2.0, 0.0, 0.0],
            "mesh": "127.0.0.1:47003",
        },
    ],
}
CONFIG = parse_fleet_config(FLEET)
RECEIVER = "F1"
CODEC = PacketCodec(bytes.fromhex(KEY_HEX), "fuzz", len(CONFIG.vehicles))


class _Clock:
    def __init__(self) -> None:
        self.now: float | None = 0.0

    def __call__(self) -> float | None:
        return self.now


def _table(node: MeshNode) -> tuple:
    return tuple((p.last, p.previous, p.status) for p in node._table.others)


def _check_counters(node: MeshNode) -> None:
    c = node.receive_counters()
    assert c["accepted"] + sum(c["dropped"].values()) == c["datagrams"], c


def _check_snapshot(node: MeshNode, until: float | None) -> None:
    snap = node.snapshot(until=until)
    f = snap.fleet
    for name in ("position", "velocity", "yaw", "yaw_rate", "acceleration"):
        values = getattr(f, name, None)
        if values is not None:
            assert np.isfinite(values).all(), f"snapshot {name} not finite: {values}"
    assert not np.isnan(snap.ages).any() and (snap.ages >= 0).all(), snap.ages


def deliver(node: MeshNode, clock: _Clock, data: bytes) -> None:
    before = _table(node)
    verdict = CODEC.decode(data)
    node._process(data)
    _check_counters(node)
    if isinstance(verdict, DropReason):
        assert _table(node) == before, f"rejected ({verdict}) datagram changed the table"
        return
    now, s = clock.now, node.settings
    accepted = any(
        p.last is not before_last
        for p, (before_last, _, _) in zip(node._table.others, before, strict=True)
    )
    if accepted and now is not None:
        t = verdict.mission_time
        assert now - s.stale_after_s <= t <= now + s.future_tolerance_s, (now, t)


def one_input(data: bytes) -> None:
    clock = _Clock()
    node = MeshNode(CONFIG, RECEIVER, clock=clock)
    for op, arg in ops.mesh_records(data, BODY_SIZE):
        if op == ops.MESH_RAW:
            deliver(node, clock, arg)
        elif op == ops.MESH_SIGNED:
            deliver(node, clock, arg + CODEC.tag(arg))
        elif op == ops.MESH_CLOCK:
            (t,) = struct.unpack("<d", arg)
            clock.now = t if math.isfinite(t) else None
        else:
            (t,) = struct.unpack("<d", arg)
            _check_snapshot(node, t if math.isfinite(t) else None)
    _check_snapshot(node, None)


def seeds() -> dict[str, bytes]:
    """Real packets from the project's encoder: a leader's stream, a replay, a clock jump."""
    from companion.mesh.packet import HealthFlags, VehicleState

    def state(t: float, x: float) -> VehicleState:
        return VehicleState(
            t,
            (x, 1.0, 2.5),
            (0.1, 0.0, 0.0),
            0.3,
            0.0,
            (0.0, 0.0, 0.1, 0.0),
            HealthFlags.ARMED | HealthFlags.OFFBOARD,
        )

    clock = lambda t: bytes([ops.MESH_CLOCK]) + struct.pack("<d", t)  # noqa: E731
    raw = lambda p: bytes([ops.MESH_RAW, len(p)]) + p  # noqa: E731
    signed = lambda p: bytes([ops.MESH_SIGNED]) + p[:BODY_SIZE]  # noqa: E731
    snap = bytes([ops.MESH_SNAPSHOT]) + struct.pack("<d", 0.05)
    seq = 1_700_000_000_000_000
    stream = b"".join(
        clock(0.02 * k) + raw(CODEC.encode(k % 2, seq + k, 10**18, state(0.02 * k, 0.1 * k)))
        for k in range(6)
    )
    first = CODEC.encode(0, seq, 10**18, state(0.0, 0.0))
    return {
        "stream": stream + snap,
        "replay": clock(0.0) + raw(first) + raw(first) + snap,
        "signed": clock(1.0) + signed(CODEC.encode(1, seq, 0, state(1.0, 3.0))) + snap,
        "restart": clock(5.0)
        + raw(CODEC.encode(0, seq, 0, state(4.9, 0.0)))
        + raw(CODEC.encode(0, 5, 0, state(5.0, 0.0)))
        + snap,
        "own": raw(CODEC.encode(2, seq, 0, state(0.0, 0.0))),
        "no_clock": clock(math.nan) + raw(first) + snap,
    }


if __name__ == "__main__":
    runner.main(one_input)
    sys.exit(0)
