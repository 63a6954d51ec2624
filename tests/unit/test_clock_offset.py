"""The mesh's per-neighbour clock offset estimate (companion/mesh/clockoffset.py)."""

from __future__ import annotations

import math
import random

from companion.mesh.clockoffset import OffsetEstimator, outside_window

S = 1_000_000_000


def test_the_minimum_of_receive_minus_send_is_the_offset_plus_the_delay_floor():
    rng = random.Random(1)
    est = OffsetEstimator(window_s=10.0)
    offset_ns, floor_ns = -1_400_000_000, 200_000  # sender 1.4 s ahead, 0.2 ms floor
    t = 50 * S
    for _ in range(500):
        t += 20_000_000
        delay = floor_ns + int(rng.expovariate(1 / 5e6))  # queueing: 5 ms mean on top
        sent = t - offset_ns - delay
        est.add(t, sent)
    assert abs(est.offset_s - (offset_ns + floor_ns) * 1e-9) < 1e-4
    assert est.samples == 500


def test_the_window_follows_a_clock_that_is_corrected():
    est = OffsetEstimator(window_s=3.0)
    t = 10 * S
    for _ in range(200):  # 4 s at +0.5 s
        t += 20_000_000
        est.add(t, t - 500_000_000)
    assert math.isclose(est.offset_s, 0.5, abs_tol=1e-9)
    for _ in range(250):  # chrony steps it: 5 s at +0.01 s
        t += 20_000_000
        est.add(t, t - 10_000_000)
    assert math.isclose(est.offset_s, 0.01, abs_tol=1e-9)


def test_our_clock_stepping_back_restarts_the_estimate():
    est = OffsetEstimator()
    est.add(100 * S, 100 * S - 3 * S)
    est.add(90 * S, 90 * S - 20_000_000)
    assert math.isclose(est.offset_s, 0.02, abs_tol=1e-9)


def test_no_packet_no_estimate_and_the_window_limits():
    assert math.isnan(OffsetEstimator().offset_s)
    assert not outside_window(math.nan, 0.3, 0.2)
    assert not outside_window(0.29, 0.3, 0.2) and not outside_window(-0.19, 0.3, 0.2)
    assert outside_window(0.31, 0.3, 0.2) and outside_window(-0.21, 0.3, 0.2)


def test_a_neighbour_whose_clock_runs_ahead_is_reported_and_warned_once(caplog):
    """Real UDP: L2's packets, signed with the fleet key and stamped by a wall clock 1.2 s
    ahead, reach F1's node; the estimate says so, one warning line names L2, telemetry flags it."""
    import asyncio
    import logging
    import socket
    import time

    from companion.mesh import MeshNode, PacketCodec, VehicleState
    from tests.fixtures.meshfleet import mesh_fleet

    async def main():
        config = mesh_fleet(2, 1)
        async with MeshNode(config, "F1", clock=lambda: None) as node:
            codec = PacketCodec(node.settings.key, config.fleet.name, len(config.vehicles))
            l2 = config.vehicle("L2")
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                for k in range(40):
                    state = VehicleState(0.02 * k, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0)
                    wall = time.time_ns() + 1_200_000_000
                    sock.sendto(codec.encode(l2.index, 1000 + k, wall, state), node.address)
                    await asyncio.sleep(0.005)
            deadline = time.monotonic() + 5.0
            while node.stats().accepted < 40 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            return node.stats(), node.receive_counters()

    with caplog.at_level(logging.WARNING, logger="companion.mesh.verify"):
        stats, counters = asyncio.run(main())
    peer = next(p for p in stats.peers if p.vehicle == "L2")
    assert -1.25 < peer.clock_offset_s < -1.15 and peer.clock_outside_window
    assert counters["clock_warning"] == ["L2"] and -1250 < counters["clock_offset_ms"]["L2"] < -1150
    warnings = [r.getMessage() for r in caplog.records if "freshness window" in r.getMessage()]
    assert len(warnings) == 1 and "L2's clock is +1.2" in warnings[0], warnings
