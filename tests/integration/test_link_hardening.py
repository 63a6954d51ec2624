"""Issue 15's MAVLink attacks, on real processes and real sockets: the link knows its autopilot.

An attacker on the same host floods a companion's MAVLink port from its own UDP port with junk,
forged COMMAND_ACKs, forged HEARTBEATs claiming HOLD and a forged LOCAL_POSITION_NED stamped
``time_boot_ms`` = 0xFFFFFFF0, while a small fleet flies under ``fleet sitl --lockstep``. It
counts every datagram that reaches its socket. Holds when: no datagram ever reaches the
attacker (setpoints go to the autopilot only), the follower stays in OFFBOARD for the whole
mission, the mission lasts its full duration (the forged clock moved nothing), the run ends
with every companion exiting 0, and the companion's link counters show the flood was dropped.

Without signing the flood starts once the follower arms, long after its companion latched the
autopilot's first HEARTBEAT (a forged HEARTBEAT that arrived before the genuine one would be
indistinguishable from it without a key: that is what signing is for). With signing it starts
before the companions do, and adds frames signed with the wrong key and a far-future timestamp.
"""

from __future__ import annotations

import ast
import asyncio
import os
import re
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.link.connection import MavlinkConnection
from companion.link.px4 import Px4Mode
from companion.link.url import LinkUrl
from sitl_bridge.toml_write import dumps
from tests.conftest import minimal_fleet
from tests.integration import test_fleet_sitl as sitl_tests
from tests.integration.test_fleet_sitl import MISSION_S, START_AT_S, ground_truth

pytestmark = pytest.mark.timeout(900)

port_block = sitl_tests.port_block  # the fixtures that take ports and always stop the runs
harnesses = sitl_tests.harnesses

KEY = bytes(range(7, 39))
WRONG_KEY = bytes(range(100, 132))
FOLLOWER_SYSID = 3  # F1 is vehicle 2 of the fleet: sysid 3


def forged_frames(sysid: int, wrong_key: bytes | None = None) -> list[bytes]:
    """One round of the attack: every frame well formed except the junk and the cut one."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    frames = [
        mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED).pack(mav),
        mav.command_ack_encode(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED
        ).pack(mav),
        mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            0x9D,
            Px4Mode.HOLD.custom_mode,
            mavlink.MAV_STATE_ACTIVE,
        ).pack(mav),
        mav.local_position_ned_encode(0xFFFFFFF0, 40.0, 40.0, -30.0, 0.0, 0.0, 0.0).pack(mav),
        os.urandom(48),
    ]
    frames.append(frames[2][:9])  # a heartbeat cut short
    if wrong_key is not None:
        mav.signing.secret_key = wrong_key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 2**47  # far in the future: would poison pymavlink's window
        frames += [_resign(mav, frames[2]), _resign(mav, frames[3])]
    return frames


def _resign(mav, frame: bytes) -> bytes:
    (msg,) = mavlink.MAVLink(None).parse_buffer(frame)
    return msg.pack(mav)


class Attacker(threading.Thread):
    """Floods ``targets`` from its own UDP port and counts what comes back to it."""

    def __init__(self, targets: list[tuple[str, int]], frames: list[bytes], pause_s: float):
        super().__init__(daemon=True)
        self.targets, self.frames, self.pause_s = targets, frames, pause_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sent = self.received = 0
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            for target in self.targets:
                for frame in self.frames:
                    try:
                        self.sock.sendto(frame, target)
                        self.sent += 1
                    except OSError:
                        pass
            self._drain()
            time.sleep(self.pause_s)
        self._drain()

    def _drain(self) -> None:
        while True:
            try:
                self.sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            self.received += 1

    def stop(self) -> None:
        self.halt.set()
        self.join(10)
        time.sleep(0.2)
        self._drain()
        self.sock.close()


def _wait_for_text(path: Path, text: str, proc, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.is_file() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def _link_summary(log: Path) -> dict:
    """The companion's link counters, from the line its link logs when it closes."""
    found = re.findall(r"link udpin:\S+: (\{.*\})", log.read_text())
    assert found, f"no link summary in {log}"
    return ast.literal_eval(found[-1])


def _fleet(tmp_path: Path, base: int, signed: bool) -> Path:
    data = sitl_tests._place(minimal_fleet(), base)
    data["fleet"]["name"] = "hijack"
    if signed:
        data["link"]["signing_key"] = KEY.hex()
        data["sitl"]["signing_key"] = KEY.hex()
    path = tmp_path / "fleet.toml"
    path.write_text(dumps(data, header=f"test_link_hardening, ports {base}..{base + 99}"))
    return path


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_flood_of_forged_messages_takes_nothing_over(tmp_path, port_block, harnesses, signed):
    base = port_block()
    config = _fleet(tmp_path, base, signed)
    out = tmp_path / "run"
    follower, leader = ("127.0.0.1", base + 2), ("127.0.0.1", base)
    attacker = Attacker(
        [follower, leader],
        forged_frames(FOLLOWER_SYSID, WRONG_KEY if signed else None),
        pause_s=0.004,
    )
    if signed:
        attacker.start()  # from before the companions start: nothing forged can be latched
    h = harnesses(config, out)
    try:
        if not signed:
            log = out / "logs" / "F1.log"
            assert _wait_for_text(log, "-> arming", h.proc, 400), "F1 never armed"
            attacker.start()
        h.wait(600)
    finally:
        if attacker.is_alive():
            attacker.stop()
    assert h.proc.returncode == 0, h.stderr[-3000:]
    assert "Traceback" not in h.stderr
    print(f"attacker sent {attacker.sent}, received {attacker.received}")
    assert attacker.sent > 2000
    assert attacker.received == 0  # not one setpoint, heartbeat or command to the attacker

    truth = ground_truth(out)
    times = sorted(truth)
    flying = [t for t in times if START_AT_S + 0.5 <= t <= START_AT_S + MISSION_S - 0.05]
    assert len(flying) > 100
    assert {truth[t]["F1"]["mode"] for t in flying} == {"OFFBOARD"}  # no forged HOLD got in
    landing = [t for t in times if truth[t]["F1"]["mode"] == "LAND"]
    assert landing and landing[0] >= START_AT_S + MISSION_S - 0.05  # the full mission flown

    for vid in ("F1", "L1"):
        text = (out / "logs" / f"{vid}.log").read_text()
        assert "autopilot switched" not in text and "rebooted" not in text
        counters = _link_summary(out / "logs" / f"{vid}.log")
        print(vid, counters)
        assert counters["latches"] == 1 and counters["reboots"] == 0
        dropped = counters["dropped"]
        assert dropped.get("foreign_address", 0) > 100, dropped
        if signed:
            assert dropped.get("unsigned", 0) + dropped.get("bad_signature", 0) > 0, dropped


# -- the latch on real sockets, in one process -----------------------------------------------


def _heartbeat(mav, mode: Px4Mode) -> bytes:
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        0x9D,
        mode.custom_mode,
        mavlink.MAV_STATE_ACTIVE,
    ).pack(mav)


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def _received(sock: socket.socket) -> int:
    n = 0
    sock.settimeout(0.2)
    try:
        while True:
            sock.recvfrom(65535)
            n += 1
    except TimeoutError:
        return n


async def _until(predicate, timeout: float = 10.0) -> None:
    """Until ``predicate()`` holds (a loaded machine may take a while to deliver a datagram)."""
    async with asyncio.timeout(timeout):
        while not predicate():
            await asyncio.sleep(0.01)


async def _send(sock: socket.socket, port: int, frame: bytes) -> None:
    sock.sendto(frame, ("127.0.0.1", port))
    await asyncio.sleep(0.1)


def test_udpin_answers_only_its_autopilot_and_relatches_after_silence():
    autopilot, attacker = _udp(), _udp()
    ap_address, attacker_address = autopilot.getsockname(), attacker.getsockname()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    ap_mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)

    async def scenario() -> dict:
        url = LinkUrl("udpin", "127.0.0.1", port)
        async with MavlinkConnection(url, 3, link_timeout_s=2.0) as link:
            admitted: list = []

            async def reader():
                async for msg in link.messages():
                    admitted.append(msg)

            task = asyncio.create_task(reader())
            ping = link.codec.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4)
            link.send(ping)  # nobody latched: sent nowhere
            await _send(attacker, port, b"\xfd junk \x00" * 8)
            await _send(autopilot, port, _heartbeat(ap_mav, Px4Mode.OFFBOARD))
            await _until(lambda: link.peer is not None)
            first_peer = link.peer
            for _ in range(20):
                attacker.sendto(_heartbeat(ap_mav, Px4Mode.HOLD), ("127.0.0.1", port))
            await _until(lambda: link.counters.dropped.get("foreign_address", 0) >= 20)
            link.send(ping)
            result = {"first": first_peer, "admitted_before_silence": len(admitted)}
            result["autopilot_got"], result["attacker_got"] = (
                _received(autopilot),
                _received(attacker),
            )
            await asyncio.sleep(2.1)  # the autopilot falls silent for the link timeout
            await _send(attacker, port, _heartbeat(ap_mav, Px4Mode.HOLD))
            await _until(lambda: link.peer is not first_peer)
            link.send(ping)
            result["second"] = link.peer
            result["attacker_after"] = _received(attacker)
            result["modes"] = [Px4Mode.decode(m.custom_mode) for m in admitted]
            result["dropped"] = dict(link.counters.dropped)
            task.cancel()
            return result

    try:
        r = asyncio.run(scenario())
    finally:
        autopilot.close()
        attacker.close()
    assert r["first"].address == ap_address and r["second"].address == attacker_address
    assert r["admitted_before_silence"] == 1  # the genuine heartbeat only
    assert r["autopilot_got"] == 1 and r["attacker_got"] == 0
    assert r["dropped"]["foreign_address"] == 20 and r["dropped"]["bad_data"] >= 1
    assert r["attacker_after"] == 1  # re-latched after the silence, as documented
    assert r["modes"] == [Px4Mode.OFFBOARD, Px4Mode.HOLD]


def test_a_clock_jump_from_the_autopilots_own_address_moves_nothing():
    """The address filter cannot stop a forger who shares the autopilot's address (or a broken
    autopilot): the clock rules do. Real sockets, the companion's receive task."""
    from companion import frames
    from companion.clock import MissionClock
    from companion.link.px4 import Px4Autopilot

    autopilot = _udp()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)

    def lpn(ms: int, x: float = 0.0) -> bytes:
        return mav.local_position_ned_encode(ms, x, 0.0, -1.0, 0.0, 0.0, 0.0).pack(mav)

    async def scenario():
        url = LinkUrl("udpin", "127.0.0.1", port)
        async with MavlinkConnection(url, 3) as link:
            ap = Px4Autopilot(link, 3, local_frame=frames.LocalFrame((0.0, 0.0, 0.0)))
            clock = MissionClock(lockstep=True, start_at_autopilot_s=5.0)
            task = asyncio.create_task(ap.receive())
            await _send(autopilot, port, _heartbeat(mav, Px4Mode.OFFBOARD))
            for k in range(5):
                await _send(autopilot, port, lpn(20_000 + 20 * k))
            await _until(lambda: ap.state is not None and ap.state.time_boot_ms == 20_080)
            before = clock.mission_time(ap.state.time_boot_ms, 0.0)
            await _send(autopilot, port, lpn(0xFFFFFFF0, x=30.0))
            await _send(autopilot, port, lpn(3, x=30.0))
            await _until(lambda: len(link.counters.dropped) >= 2)
            after = clock.mission_time(ap.state.time_boot_ms, 0.0)
            position = ap.state.position.copy()
            task.cancel()
            return before, after, position, dict(link.counters.dropped), ap.rebooted

    try:
        before, after, position, dropped, rebooted = asyncio.run(scenario())
    finally:
        autopilot.close()
    assert before == after == pytest.approx(15.08)
    assert position[1] == 0.0  # the forged x (north) = 30 m never became the state
    assert dropped["time_forward"] == 1 and dropped["time_backward"] == 1 and not rebooted
