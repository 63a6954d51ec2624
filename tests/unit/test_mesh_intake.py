"""The mesh receive budget (companion/mesh/intake.py): pure, the clock handed in."""

from __future__ import annotations

from companion.mesh.intake import MIN_RATE_HZ, Intake

PEERS = [("127.0.0.1", 21001), ("127.0.0.1", 21002)]
STRANGER = ("127.0.0.1", 40000)


def test_budget_scales_with_the_fleet_and_has_a_floor():
    assert Intake.for_fleet(PEERS, False, 50.0).rate_hz == 8.0 * 50.0 * 2
    assert Intake.for_fleet(PEERS[:1], False, 10.0).rate_hz == MIN_RATE_HZ
    big = Intake.for_fleet([("127.0.0.1", 21000 + k) for k in range(31)], False, 50.0)
    assert big.rate_hz == 8.0 * 50.0 * 31 and big.burst == 0.25 * big.rate_hz


def test_within_budget_everything_is_verified():
    intake = Intake(PEERS, False, rate_hz=1000.0, burst=50.0)
    now = 0.0
    for k in range(2000):  # 600/s for 3.3 s: a sixth of it from peers
        now += 1 / 600
        assert intake.admit(STRANGER if k % 6 else PEERS[k % 2], now)
    assert intake.counters() == {"unknown": 0, "budget": 0}


def test_a_flood_is_shed_strangers_first_and_peers_keep_their_share():
    intake = Intake(PEERS, False, rate_hz=1000.0, burst=50.0)
    now, peers_ok, strangers_ok = 0.0, 0, 0
    for k in range(100_000):  # 1 s: 100k strangers, a peer datagram every 10 ms
        now = k * 1e-5
        if k % 1000 == 0:
            peers_ok += intake.admit(PEERS[0], now)
        strangers_ok += intake.admit(STRANGER, now)
    assert peers_ok == 100  # every genuine packet verified
    assert strangers_ok <= 1000 + 25  # the budget (and half the bucket) bounds the work
    assert intake.shed_unknown == 100_000 - strangers_ok and intake.shed_budget == 0


def test_peers_beyond_the_whole_budget_are_shed_and_counted():
    intake = Intake(PEERS, False, rate_hz=100.0, burst=10.0)
    admitted = sum(intake.admit(PEERS[1], 0.0) for _ in range(30))
    assert admitted == 10 and intake.shed_budget == 20


def test_multicast_matches_the_host_only():
    intake = Intake([("127.0.0.1", 5000)], True, rate_hz=100.0, burst=10.0)
    for _ in range(9):  # drain to below the strangers' floor
        intake.admit(("127.0.0.1", 6000), 0.0)
    assert intake.admit(("127.0.0.1", 7777), 0.0)  # same host: a vehicle
    assert not intake.admit(("10.9.9.9", 5000), 0.0)
