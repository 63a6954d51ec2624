"""A flood at a mesh port on real loopback sockets: bounded work, genuine traffic kept, counted."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
import time

import pytest

from companion.mesh import NeighbourStatus
from companion.mesh.packet import KIND_STATE, MAGIC, PACKET_SIZE, VERSION, PacketCodec
from companion.mesh.settings import parse_mesh_section
from tests.fixtures.meshfleet import mesh_fleet
from tests.integration.test_mesh_udp import WallClock, chatter, running, until

pytestmark = pytest.mark.timeout(120)


async def test_a_flood_is_shed_unverified_and_neighbours_stay_alive() -> None:
    config = mesh_fleet(2, 1)
    budget = 8.0 * parse_mesh_section(config).rate_hz * 2  # companion/mesh/intake.py
    clock = WallClock()
    async with running(config, clock) as nodes:
        target = nodes["F1"]
        sender = asyncio.create_task(chatter({"L1": nodes["L1"], "L2": nodes["L2"]}, clock))
        try:
            assert await until(lambda: target.latest("L1") is not None)
            before = target.receive_counters()
            started = time.monotonic()
            # shaped to pass the socket's kernel filter (size, magic, version, fleet), so it
            # reaches the node's intake, which must shed it by its unknown source address
            fleet = PacketCodec(b"k" * 16, config.fleet.name, 3).fleet
            header = MAGIC + bytes([VERSION, KIND_STATE]) + struct.pack("!I", fleet)
            junk = header + b"\x00" * (PACKET_SIZE - len(header))
            sent = 0
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                attacker.setblocking(False)
                while time.monotonic() - started < 1.5:
                    for _ in range(200):
                        with contextlib.suppress(BlockingIOError):
                            attacker.sendto(junk, target.address)
                            sent += 1
                    await asyncio.sleep(0)  # let the nodes run between bursts
            await asyncio.sleep(0.3)
            elapsed = time.monotonic() - started
            after = target.receive_counters()
            verified = after["datagrams"] - before["datagrams"]
            shed = after["shed"]["unknown"] - before["shed"]["unknown"]
            assert sent > 5 * budget * elapsed, "the flood was not a flood"
            assert shed > 0 and after["shed"]["budget"] == 0
            assert verified <= budget * elapsed + 100  # bounded work (genuine included)
            for p in target.stats().peers:
                assert p.status is NeighbourStatus.ALIVE, p
                assert p.age_s < 0.5, p
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
