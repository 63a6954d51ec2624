"""Per-neighbour loss counts for the telemetry (``MeshNode.peer_counts``), on real UDP.

L2 sends 60 signed states with sequence numbers 1000..1059 to F1's node, skipping every third
one (the gaps a lossy radio leaves): F1 counts 40 received of 60 expected from L2, and nothing
from L1, which it never heard.
"""

from __future__ import annotations

import asyncio
import socket
import time

from companion.mesh import MeshNode, PacketCodec, VehicleState
from tests.fixtures.meshfleet import mesh_fleet


def test_peer_counts_are_received_and_expected_per_neighbour():
    async def main():
        config = mesh_fleet(2, 1)
        async with MeshNode(config, "F1", clock=lambda: None) as node:
            codec = PacketCodec(node.settings.key, config.fleet.name, len(config.vehicles))
            l2 = config.vehicle("L2")
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                for k in range(60):
                    if k % 3 == 1:
                        continue  # lost on the way
                    state = VehicleState(0.02 * k, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0)
                    sock.sendto(
                        codec.encode(l2.index, 1000 + k, time.time_ns(), state), node.address
                    )
                    await asyncio.sleep(0.002)
            deadline = time.monotonic() + 5.0
            while node.stats().accepted < 40 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            return node.peer_counts(), node.stats()

    counts, stats = asyncio.run(main())
    assert counts == {"L1": [0, 0], "L2": [40, 60]}
    peer = next(p for p in stats.peers if p.vehicle == "L2")
    assert (peer.received, peer.expected) == (40, 60)  # the same counts as the mesh's stats
