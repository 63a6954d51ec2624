"""The mesh over real UDP sockets on loopback: exchange, attacks, loss and return, delay, lockstep.

Every node is a real :class:`MeshNode` with its own socket; attackers are plain UDP sockets.
Wall-clock bounds are loose on purpose (a shared 2-core machine): they check the mechanism,
the benchmarks measure it.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
import struct
import time
from collections.abc import AsyncIterator, Callable

import pytest

from companion.mesh import (
    DropReason,
    HealthFlags,
    MeshEventKind,
    MeshNode,
    NeighbourStatus,
    PacketCodec,
    VehicleState,
)
from companion.mesh.packet import BODY_SIZE, MAGIC
from companion.mesh.settings import parse_mesh_section
from tests.fixtures.meshfleet import free_udp_ports, mesh_fleet

pytestmark = pytest.mark.timeout(120)


class ManualClock:
    """A mission clock the test moves by hand (lockstep-like: time stands still otherwise)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class WallClock:
    """Mission time = wall time since the test started, shared by every node."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def __call__(self) -> float:
        return time.monotonic() - self.t0


NO_FLAGS = HealthFlags(0)


def state(t: float, k: int = 0, flags: HealthFlags = NO_FLAGS) -> VehicleState:
    return VehicleState(t, (float(k), 1.0, 2.0), (0.1, 0.0, 0.0), 0.5, 0.0, (0, 0, 0.1, 0), flags)


@contextlib.asynccontextmanager
async def running(config, clock, ids=None, **kw) -> AsyncIterator[dict[str, MeshNode]]:
    ids = ids if ids is not None else config.ids
    async with contextlib.AsyncExitStack() as stack:
        nodes = {}
        for vid in ids:
            nodes[vid] = await stack.enter_async_context(MeshNode(config, vid, clock=clock, **kw))
        yield nodes


async def until(predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.01)
    return predicate()


async def chatter(nodes: dict[str, MeshNode], clock, period: float = 0.02) -> None:
    """Every node sends its state each period until cancelled (a control loop's sends)."""
    while True:
        t = clock()
        for k, node in enumerate(nodes.values()):
            node.send(state(t, k))
        await asyncio.sleep(period)


# -- exchange --------------------------------------------------------------------------------


async def test_every_vehicle_hears_every_other() -> None:
    config = mesh_fleet(3, 2)
    clock = ManualClock(1.0)
    async with running(config, clock) as nodes:
        for k, node in enumerate(nodes.values()):
            assert node.send(state(1.0, k))
        assert await until(lambda: all(n.stats().accepted == 4 for n in nodes.values()))
        for me, node in nodes.items():
            snap = node.snapshot()
            assert snap.known.all() and not snap.lost.any()
            assert [p[0] for p in snap.fleet.position] == [0.0, 1.0, 2.0, 3.0, 4.0]
            assert snap.fleet.acceleration[0].tolist() == pytest.approx([0, 0, 0.1, 0])
            assert snap.ages.tolist() == [0.0] * 5  # manual clock: everything stamped now
            assert all(node.status(v) is NeighbourStatus.ALIVE for v in config.ids if v != me)


async def test_rows_of_unheard_vehicles_are_zero_not_nan() -> None:
    config = mesh_fleet(2, 1)
    async with running(config, ManualClock(0.0), ids=["F1"]) as nodes:
        snap = nodes["F1"].snapshot(own=state(0.0, 7))
        assert snap.known.tolist() == [False, False, True]
        assert snap.fleet.position.tolist() == [[0, 0, 0], [0, 0, 0], [7.0, 1.0, 2.0]]
        assert snap.ages[2] == 0.0 and snap.ages[0] == float("inf")


async def test_send_rate_is_limited_on_mission_time() -> None:
    config = mesh_fleet(1, 1, rate_hz=25.0)  # control at 50 Hz, mesh at 25 Hz
    async with running(config, ManualClock()) as nodes:
        sent = [nodes["L1"].send(state(k * 0.02)) for k in range(10)]
        assert sent == [True, False] * 5
        assert nodes["L1"].send(state(0.19), force=True)
        assert nodes["L1"].send(state(0.0))  # time went backwards (new mission): sends


async def test_a_second_node_for_the_same_vehicle_cannot_bind() -> None:
    config = mesh_fleet(1, 1)
    async with running(config, ManualClock(), ids=["L1"]):
        with pytest.raises(OSError, match=r"mesh: cannot bind 127\.0\.0\.1:\d+ for L1"):
            async with MeshNode(config, "L1", clock=ManualClock()):
                pass


# -- attacks and garbage ---------------------------------------------------------------------


async def test_bad_datagrams_are_dropped_and_counted_while_good_traffic_flows() -> None:
    config = mesh_fleet(2, 1)
    settings = parse_mesh_section(config)
    clock = WallClock()
    good = PacketCodec(settings.key, config.fleet.name, 3)
    forger = PacketCodec(b"not the fleet key, 32 bytes long", config.fleet.name, 3)
    bigger = PacketCodec(settings.key, config.fleet.name, 9)
    rng = random.Random(7)
    async with running(config, clock) as nodes:
        target = nodes["F1"]
        sender = asyncio.create_task(chatter({"L1": nodes["L1"], "L2": nodes["L2"]}, clock))
        try:
            assert await until(lambda: target.latest("L1") is not None)
            before = target.stats()
            heard_before = {p.vehicle: p.received for p in before.peers}

            rec = target.latest("L1")
            replica = good.encode(
                rec.sender,
                rec.seq,
                rec.wall_ns,
                VehicleState(
                    rec.mission_time, rec.position, rec.velocity, rec.yaw, rec.yaw_rate,
                    rec.command, rec.flags,
                ),
            )  # fmt: skip
            fresh = good.encode(0, 1, time.time_ns(), state(clock()))
            body = fresh[:BODY_SIZE]
            v2 = body[:2] + b"\x02" + body[3:]
            attacks: list[tuple[bytes, DropReason]] = [
                (forger.encode(0, 2**62, time.time_ns(), state(clock())), DropReason.TAG),
                (body, DropReason.SIZE),  # unsigned: no tag at all
                (body + bytes(16), DropReason.TAG),  # zero tag
                (replica, DropReason.REPLAY),  # an exact copy of what L1 sent
                (replica, DropReason.REPLAY),
                (fresh[:57], DropReason.SIZE),  # truncated
                (fresh + b"\0" * 900, DropReason.SIZE),  # oversize
                (v2 + good.tag(v2), DropReason.VERSION),
                (bigger.encode(7, 1, 1, state(clock())), DropReason.SENDER),  # unknown sender
                (good.encode(2, 1, 1, state(clock())), DropReason.OWN),  # claims to be F1
                (b"", DropReason.SIZE),
            ]
            for _ in range(40):  # random datagrams of every size
                n = rng.choice([1, 50, 99, 100, 101, 1400])
                attacks.append((rng.randbytes(n), DropReason.SIZE if n != 100 else None))
            for _ in range(20):  # right size and header, random rest
                header = MAGIC + b"\x01\x01" + struct.pack("!IH", good.fleet, 1)
                attacks.append((header + rng.randbytes(100 - len(header)), DropReason.TAG))

            expected = {r: 0 for r in DropReason}
            kernel_before = target.kernel_drops()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                for data, reason in attacks:
                    attacker.sendto(data, target.address)
                    if reason is not None:
                        expected[reason] += 1
                    await asyncio.sleep(0.002)
            # random 100-byte datagrams: no magic, so the socket filter sheds them too
            n_unknown = sum(1 for _, r in attacks if r is None)
            # The wrong size, magic, version and fleet never reach the node: the kernel sheds
            # them (companion/mesh/kernel_filter.py) and counts them as this socket's drops.
            shed = sum(expected.pop(r) for r in KERNEL_SHED) + n_unknown

            def counted() -> int:
                d = target.stats().dropped
                return sum(d[r] - before.dropped[r] for r in DropReason)

            def kernel() -> int:
                return target.kernel_drops() - kernel_before

            assert await until(lambda: counted() >= sum(expected.values()), 5.0)
            assert await until(lambda: kernel() >= shed, 5.0)
            after = target.stats()
            delta = {r: after.dropped[r] - before.dropped[r] for r in DropReason}
            for reason, count in expected.items():
                assert delta[reason] == count, (reason, delta)
            assert all(delta[r] == 0 for r in KERNEL_SHED), delta
            assert kernel() == shed
            # Good traffic kept flowing throughout, and nothing bad was accepted.
            await asyncio.sleep(0.2)
            final = {p.vehicle: p for p in target.stats().peers}
            for vid in ("L1", "L2"):
                assert final[vid].received > heard_before[vid] + 5
                assert final[vid].status is NeighbourStatus.ALIVE
            assert target.latest("L1").seq < 2**62
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender


KERNEL_SHED = (DropReason.SIZE, DropReason.MAGIC, DropReason.VERSION, DropReason.FLEET)


async def test_stale_future_window_and_sender_restart() -> None:
    config = mesh_fleet(2, 1)  # L1, L2 are played by the test's own codec
    settings = parse_mesh_section(config)
    codec = PacketCodec(settings.key, config.fleet.name, 3)
    clock = ManualClock(10.0)
    async with running(config, clock, ids=["F1"]) as nodes:
        f1 = nodes["F1"]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:

            def send(seq: int, t: float) -> None:
                s.sendto(codec.encode(0, seq, time.time_ns(), state(t)), f1.address)

            send(1000, 10.0)  # good
            send(1001, 10.0 - 0.26)  # older than stale_after_s (0.25)
            send(1002, 10.0 + 0.11)  # beyond future_tolerance_s (0.1)
            send(1003, 10.0 + 0.05)  # slightly ahead: fine
            send(1003 - 64, 10.0)  # below the 64-packet window, not newer: refused
            send(1002, 10.0 + 0.06)  # 1002 was never accepted (it was future): fine now
            send(1002, 10.0 + 0.06)  # ... but only once
            assert await until(lambda: f1.stats().datagrams == 7)
            clock.t = 20.0
            send(5, 20.0)  # restarted companion: sequence back to 5, mission time newer
            send(6, 20.0)
            assert await until(lambda: f1.stats().datagrams == 9)
        st = f1.stats()
        assert st.accepted == 5
        d = st.dropped
        assert (d[DropReason.STALE], d[DropReason.FUTURE], d[DropReason.WINDOW]) == (1, 1, 1)
        assert d[DropReason.REPLAY] == 1
        l1 = st.peers[0]
        assert l1.restarts == 1 and l1.received == 2 and l1.expected == 2
        assert f1.latest("L1").seq == 6


async def test_no_clock_yet_skips_timestamp_checks() -> None:
    config = mesh_fleet(1, 1)
    settings = parse_mesh_section(config)
    codec = PacketCodec(settings.key, config.fleet.name, 2)
    async with running(config, lambda: None, ids=["F1"]) as nodes:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(codec.encode(0, 1, time.time_ns(), state(1e6)), nodes["F1"].address)
        assert await until(lambda: nodes["F1"].stats().accepted == 1)
        assert nodes["F1"].snapshot().ages[0] < 1.0  # monotonic age since arrival


# -- loss and recovery -----------------------------------------------------------------------


async def test_a_stopped_vehicle_is_lost_after_the_timeout_and_recovers_on_return() -> None:
    config = mesh_fleet(2, 1, timeout_s=0.3, stale_after_s=0.2)
    clock = WallClock()
    events = []
    async with contextlib.AsyncExitStack() as stack:
        f1 = await stack.enter_async_context(
            MeshNode(config, "F1", clock=clock, on_event=events.append)
        )
        l2 = await stack.enter_async_context(MeshNode(config, "L2", clock=clock))
        l1 = MeshNode(config, "L1", clock=clock)
        await l1.__aenter__()
        talk = asyncio.create_task(chatter({"L1": l1, "L2": l2, "F1": f1}, clock))
        try:
            assert await until(lambda: f1.status("L1") is NeighbourStatus.ALIVE)
            await asyncio.sleep(0.2)
            assert f1.lost == frozenset()
            # Stop L1 (its companion dies: no more packets).
            talk.cancel()
            await asyncio.gather(talk, return_exceptions=True)
            await l1.__aexit__(None, None, None)
            stopped = clock()
            talk = asyncio.create_task(chatter({"L2": l2, "F1": f1}, clock))
            assert await until(lambda: "L1" in f1.lost, 5.0)
            lost_at = clock()
            lost_event = next(e for e in events if e.kind is MeshEventKind.LOST)
            assert lost_event.vehicle == "L1" and lost_event.age_s > 0.3
            assert 0.3 - 0.05 <= lost_at - stopped < 0.3 + 1.0  # last packet was before `stopped`
            snap = f1.snapshot()
            assert snap.lost.tolist() == [True, False, False]
            assert snap.known[0] and snap.ages[0] > 0.3  # the last state is kept, marked lost
            assert f1.status("L2") is NeighbourStatus.ALIVE
            # L1 comes back (a new process on the same address): recovered on its next packet.
            l1 = MeshNode(config, "L1", clock=clock)
            await l1.__aenter__()
            l1.send(state(clock()))
            assert await until(lambda: f1.status("L1") is NeighbourStatus.ALIVE, 5.0)
            kinds = [(e.kind, e.vehicle) for e in events]
            assert kinds.count((MeshEventKind.RECOVERED, "L1")) == 1
            assert kinds.index((MeshEventKind.LOST, "L1")) < kinds.index(
                (MeshEventKind.RECOVERED, "L1")
            )
            assert not f1.snapshot().lost.any()
        finally:
            talk.cancel()
            await asyncio.gather(talk, return_exceptions=True)
            await l1.__aexit__(None, None, None)


async def test_a_vehicle_never_heard_is_lost_after_the_timeout_and_events_iterate() -> None:
    config = mesh_fleet(2, 1, timeout_s=0.2, stale_after_s=0.1)
    clock = ManualClock(0.0)
    async with running(config, clock, ids=["F1", "L1"]) as nodes:
        f1 = nodes["F1"]
        nodes["L1"].send(state(0.0))
        assert await until(lambda: f1.latest("L1") is not None)
        clock.t = 0.15
        nodes["L1"].send(state(0.15))
        await asyncio.sleep(0.1)
        assert f1.status("L2") is NeighbourStatus.PENDING
        clock.t = 0.25  # L2 silent since the start for longer than timeout_s
        snap = f1.snapshot()
        assert snap.lost.tolist() == [False, True, False]
        seen = []
        async with asyncio.timeout(2.0):
            async for event in f1.events():
                seen.append((event.kind, event.vehicle))
                if event.kind is MeshEventKind.LOST:
                    break
        assert seen == [(MeshEventKind.HEARD, "L1"), (MeshEventKind.LOST, "L2")]


# -- delay stage -----------------------------------------------------------------------------


async def test_delay_stage_adds_the_configured_delay_and_jitter() -> None:
    config = mesh_fleet(1, 1, delay_ms=40.0, jitter_ms=10.0, seed=1)
    clock = WallClock()
    async with running(config, clock) as nodes:
        for k in range(150):
            nodes["L1"].send(state(clock(), k), force=True)  # 200 Hz, above the rate limit
            await asyncio.sleep(0.005)
        assert await until(lambda: nodes["F1"].stats().accepted == 150, 5.0)
        samples = nodes["F1"].latency_samples()
        lat = nodes["F1"].stats().latency
    # The lower bound is hard (the stage never releases early); the upper side allows for a
    # busy machine's scheduling delay: most packets, not all, must sit inside the band.
    assert lat.min_ms >= 30.0 - 0.5
    assert 33.0 <= lat.p50_ms <= 47.0 + 15.0
    in_band = ((samples >= 29.5) & (samples <= 50.0 + 10.0)).mean()
    assert in_band >= 0.8, f"{in_band:.0%} within 30-60 ms"
    assert lat.p99_ms - lat.min_ms >= 12.0  # jitter really spreads them (uniform ±10 ms)


async def test_without_delay_loopback_latency_is_small() -> None:
    config = mesh_fleet(1, 1)
    clock = WallClock()
    async with running(config, clock) as nodes:
        for k in range(50):
            nodes["L1"].send(state(clock(), k), force=True)
            await asyncio.sleep(0.002)
        assert await until(lambda: nodes["F1"].stats().accepted == 50)
        assert nodes["F1"].stats().latency.p50_ms < 20.0


# -- lockstep wait ---------------------------------------------------------------------------


async def test_wait_for_returns_when_every_vehicle_not_lost_has_the_stamp() -> None:
    config = mesh_fleet(2, 1, timeout_s=0.5, stale_after_s=0.25)
    clock = ManualClock(0.0)
    async with running(config, clock) as nodes:
        f1, l1, l2 = nodes["F1"], nodes["L1"], nodes["L2"]
        for t in (0.0, 0.02):  # 50 Hz steps
            clock.t = t
            l1.send(state(t))
            l2.send(state(t))
        assert await f1.wait_for(0.02, 2.0)
        clock.t = 0.04
        waiter = asyncio.create_task(f1.wait_for(0.04, 5.0))
        l1.send(state(0.04))
        await asyncio.sleep(0.1)
        assert not waiter.done() and f1.behind(0.04) == ("L2",)
        l2.send(state(0.04))
        assert await asyncio.wait_for(waiter, 2.0) is True
        # Timeout: nobody sends 0.06; wait_for gives up after its wall-clock timeout.
        t0 = time.monotonic()
        assert await f1.wait_for(0.06, 0.2) is False
        assert 0.15 <= time.monotonic() - t0 < 2.0
        # A lost vehicle is not waited for.
        clock.t = 0.6
        l1.send(state(0.6))
        assert await until(lambda: f1.latest("L1").mission_time == 0.6)
        assert await f1.wait_for(0.6, 2.0) is True
        assert f1.lost == frozenset({"L2"})


async def test_a_vehicle_that_said_it_is_done_is_not_waited_for() -> None:
    """End of a lockstep run: a companion landed, disarmed and exiting sends DONE with its last
    states; its neighbours then stop waiting for it at once instead of 50 ms a tick until it is
    declared lost. Landed alone (on the ground before the start, or not yet disarmed) is waited
    for as before."""
    config = mesh_fleet(2, 1, timeout_s=0.5, stale_after_s=0.25)
    clock = ManualClock(0.0)
    async with running(config, clock) as nodes:
        f1, l1, l2 = nodes["F1"], nodes["L1"], nodes["L2"]
        landed = HealthFlags.LANDED | HealthFlags.LANDING
        clock.t = 0.02
        l1.send(state(0.02))
        l2.send(state(0.02, flags=landed))
        assert await f1.wait_for(0.02, 2.0)
        clock.t = 0.04
        l1.send(state(0.04))
        assert await until(lambda: f1.latest("L1").mission_time == 0.04)
        assert f1.behind(0.04) == ("L2",)  # landed, not done: still awaited
        assert await f1.wait_for(0.04, 0.1) is False
        l2.send(state(0.04, flags=landed | HealthFlags.DONE))
        assert await until(lambda: f1.latest("L2").mission_time == 0.04)
        clock.t = 0.06  # L2 has exited: only L1 sends
        l1.send(state(0.06))
        assert await until(lambda: f1.latest("L1").mission_time == 0.06)
        assert f1.behind(0.06) == () and await f1.wait_for(0.06, 5.0) is True
        assert f1.lost == frozenset()  # not waited for, and not (yet) lost either


# -- multicast -------------------------------------------------------------------------------


async def test_multicast_reaches_everyone_and_own_echo_is_dropped() -> None:
    port = free_udp_ports(1)[0]
    config = mesh_fleet(2, 1, multicast=f"239.255.{random.randint(0, 255)}.7:{port}")
    clock = ManualClock(1.0)
    try:
        ctx = running(config, clock)
        nodes = await ctx.__aenter__()
    except OSError as exc:
        pytest.skip(f"no multicast on this host: {exc}")
    try:
        for k, node in enumerate(nodes.values()):
            node.send(state(1.0, k))
        assert await until(lambda: all(n.stats().accepted == 2 for n in nodes.values()))
        for node in nodes.values():
            assert node.stats().dropped[DropReason.OWN] == 1
            assert node.snapshot().known.all()
    finally:
        await ctx.__aexit__(None, None, None)
