"""The unicast fan-out order rotates per send, so a rate-limited link starves nobody."""

from __future__ import annotations

from collections import Counter

from companion.mesh import MeshNode, VehicleState
from tests.fixtures.meshfleet import mesh_fleet


class RecordingSocket:
    """Stands in for the node's UDP socket: remembers every ``sendto`` in order."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, int]] = []

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:
        self.sent.append(address)
        return len(data)


def fan_outs(node: MeshNode, sends: int) -> list[list[tuple[str, int]]]:
    sock = RecordingSocket()
    node._transport.sock = sock  # no event loop needed: send() only calls sendto
    out = []
    for k in range(sends):
        before = len(sock.sent)
        assert node.send(VehicleState(0.02 * k, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0))
        out.append(sock.sent[before:])
    node._transport.sock = None
    return out


def test_every_send_reaches_everyone_once_and_the_first_copy_rotates():
    config = mesh_fleet(leaders=2, followers=4)
    node = MeshNode(config, "F2", clock=lambda: 0.0)
    others = [v.mesh_address for v in config.vehicles if v.id != "F2"]
    rounds = fan_outs(node, 3 * len(others))
    for dests in rounds:
        assert sorted(dests) == sorted(others)  # one copy each, no one skipped
    firsts = [dests[0] for dests in rounds]
    lasts = Counter(dests[-1] for dests in rounds)
    assert firsts[: len(others)] == others[3:] + others[:3]  # own index 3 offsets the start
    assert len(set(firsts[: len(others)])) == len(others)  # each vehicle first once per cycle
    assert set(lasts.values()) == {3}  # and last equally often: 3 cycles of 5 sends
    # the order within a send is the fleet order, rotated
    for dests in rounds:
        k = others.index(dests[0])
        assert dests == others[k:] + others[:k]


def test_senders_start_at_different_vehicles():
    config = mesh_fleet(leaders=2, followers=2)
    starts = {}
    for vid in config.ids:
        node = MeshNode(config, vid, clock=lambda: 0.0)
        starts[vid] = fan_outs(node, 1)[0][0]
    assert len(set(starts.values())) > 1


def test_multicast_sends_one_datagram():
    config = mesh_fleet(leaders=2, followers=2, multicast="239.255.42.1:15999")
    node = MeshNode(config, "L1", clock=lambda: 0.0)
    rounds = fan_outs(node, 4)
    assert rounds == [[("239.255.42.1", 15999)]] * 4
