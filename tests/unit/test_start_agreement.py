"""The fleet's start rule (companion/start.py) and its announcements over real UDP."""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest

from companion.mesh import HealthFlags, MeshNode, VehicleState
from companion.start import agreed_us, from_wire, missing, to_wire
from tests.fixtures.meshfleet import mesh_fleet

EPOCH_US = 1_767_225_600_000_000


def test_the_start_waits_for_the_slowest_vehicle_and_every_vehicle_computes_it_alike():
    ready = [EPOCH_US + 5_040_000, EPOCH_US + 9_310_000, EPOCH_US + 6_000_000]
    assert agreed_us(ready, 2.0) == EPOCH_US + 11_310_000
    # the same inputs in any order (each vehicle holds its own row first) give the same instant
    assert agreed_us(list(reversed(ready)), 2.0) == agreed_us(ready, 2.0)


def test_no_start_while_a_vehicle_is_unheard_and_the_line_names_it():
    times = [EPOCH_US, None, EPOCH_US + 1]
    assert agreed_us(times, 1.0) is None
    assert missing(times, ["L1", "L2", "F1"]) == ["L2"]
    assert agreed_us([], 1.0) is None


def test_fleet_times_survive_the_wire_to_the_microsecond():
    for t in (EPOCH_US, EPOCH_US + 1, EPOCH_US + 123_456_789, int(time.time() * 1e6)):
        assert from_wire(to_wire(t)) == t


@pytest.mark.timeout(60)
def test_announcements_over_udp_reach_every_node_and_skip_the_freshness_checks():
    """A node whose mission clock already runs (t = 50 s) still takes a neighbour's READY and
    PRIMED, stamped with Unix fleet times, and keeps them out of its state table."""

    async def main() -> None:
        config = mesh_fleet(2, 1)
        async with contextlib.AsyncExitStack() as stack:
            nodes = {
                vid: await stack.enter_async_context(MeshNode(config, vid, clock=lambda: 50.0))
                for vid in config.ids
            }
            ready, primed = EPOCH_US + 1_000_000, EPOCH_US + 4_500_000
            a, b = config.ids[0], config.ids[1]
            pos = (0.0, 0.0, 0.0)
            nodes[a].announce(
                VehicleState(to_wire(ready), pos, pos, 0.0, 0.0, flags=HealthFlags.READY), 0.0
            )
            nodes[b].announce(
                VehicleState(
                    to_wire(primed),
                    pos,
                    pos,
                    0.0,
                    0.0,
                    flags=HealthFlags.PRIMED | HealthFlags.ARMED,
                ),
                0.0,
            )
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                rows = nodes[config.ids[2]].stage_times()
                if rows[0][0] is not None and rows[1][1] is not None:
                    break
                await asyncio.sleep(0.01)
            rows = nodes[config.ids[2]].stage_times()
            assert (
                rows[0] == (ready, None) and rows[1] == (None, primed) and rows[2] == (None, None)
            )
            stats = nodes[config.ids[2]].stats()
            assert not any(stats.dropped.values()), stats.dropped
            assert nodes[config.ids[2]].latest(a) is None  # not a state
            # rate limit: a second announcement within the period is not sent
            assert not nodes[a].announce(
                VehicleState(to_wire(ready), pos, pos, 0.0, 0.0, flags=HealthFlags.READY), 0.001
            )

    asyncio.run(main())
