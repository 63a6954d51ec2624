"""Several vehicles in one bridge: no cross-talk, and one vehicle's garbage never reaches another.

While vehicle 2 hovers, vehicle 1's port gets random bytes, truncated and corrupted frames,
NaN and absurd setpoints and commands, commands for other systems. The process must survive,
count all of it against vehicle 1, keep vehicle 2 exactly where it was, and still answer
vehicle 1's next valid command.
"""

from __future__ import annotations

import json
import math
import random
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.modes import NavState
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import wait_standby, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

NAN = math.nan
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
OK = mavlink.MAV_RESULT_ACCEPTED


def test_commands_reach_only_their_addressee(tmp_path, bridges):
    fleet = write_fleet(tmp_path, n=2)
    bridges(fleet, "--realtime")
    one, two = fleet.client(0), fleet.client(1)
    assert wait_standby(one, 1) and wait_standby(two, 2)
    assert one.command_acks(2, ARM, 1, timeout=2.0) == []  # for sysid 2, sent to sysid 1
    assert two.command_acks(1, ARM, 1, timeout=2.0) == []  # and the other way round
    assert one.command_acks(1, ARM, 1)[0].result == OK
    assert one.heartbeat_state(1).base_mode & 128
    assert not two.heartbeat_state(2).base_mode & 128
    one.command(1, ARM, 0, target_component=7)  # another component of sysid 1: ignored
    time.sleep(0.5)
    assert one.heartbeat_state(1).base_mode & 128


def _garbage(client, rng: random.Random, codec: mavlink.MAVLink) -> None:
    good = mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec)
    kind = rng.randrange(8)
    if kind == 0:
        client.send_raw(rng.randbytes(rng.randrange(1, 300)))
    elif kind == 1:
        client.send_raw(good[: rng.randrange(1, len(good))])
    elif kind == 2:
        bad = bytearray(good)
        bad[rng.randrange(1, len(bad))] ^= 1 << rng.randrange(8)
        client.send_raw(bytes(bad))
    elif kind == 3:
        values = tuple(rng.choice([NAN, math.inf, -math.inf, 1e30, -1e9, 0.0]) for _ in range(11))
        client.setpoint(1, rng.randrange(0, 0x1000), values, frame=rng.choice([1, 7, 8, 42]))
    elif kind == 4:
        params = [rng.choice([NAN, math.inf, 1e30, -1.0, 21196.0, 3.0]) for _ in range(7)]
        client.command(1, rng.choice([ARM, 176, 22, 21, 511, 512, 179, 192, 4242]), *params)
    elif kind == 5:
        name = rng.choice([b"COM_OF_LOSS_T", b"MAV_SYS_ID", b"\xff\xfe", b"NOPE"])
        value = rng.choice([NAN, 1e30, -5.0, struct.unpack("<f", rng.randbytes(4))[0]])
        client.send(mavlink.MAVLink_param_set_message(1, 1, name, value, rng.choice([6, 9, 1])))
    elif kind == 6:
        client.send_raw(good + rng.randbytes(20))  # a valid frame followed by junk
    else:  # addressed to other systems (one for us would, rightly, lock this client out)
        target = rng.choice([2, 3, 0, 255])
        client.send(mavlink.MAVLink_setup_signing_message(target, 1, list(rng.randbytes(32)), 1))


def test_fuzzing_vehicle_one_leaves_vehicle_two_flying(tmp_path, bridges):
    fleet = write_fleet(tmp_path, n=2)
    proc = bridges(fleet, "--realtime", "--out", str(tmp_path / "run"))
    one, two = fleet.client(0), fleet.client(1)
    assert wait_standby(two, 2) and wait_standby(one, 1)
    assert two.command_acks(2, ARM, 1)[0].result == OK
    assert two.command_acks(2, mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0].result == OK
    hold = NavState.HOLD.custom_mode
    deadline = time.monotonic() + 30.0
    while (hb := two.heartbeat_state(2, 3.0)) is None or hb.custom_mode != hold:
        assert time.monotonic() < deadline, "vehicle 2 never finished its takeoff"
    time.sleep(2.0)  # let the hold settle
    before = two.fresh("LOCAL_POSITION_NED")
    assert before is not None and -before.z > 2.2

    rng = random.Random(1234)
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sent = 0
    deadline = time.monotonic() + 4.0
    while time.monotonic() < deadline:
        for _ in range(20):
            _garbage(one, rng, codec)
            sent += 1
        time.sleep(0.01)
    one.command_acks(1, ARM, 0, timeout=1.0)  # settle vehicle 1 before checking it

    assert proc.proc.poll() is None, "the bridge died"
    two.flush()
    hb = two.heartbeat_state(2, 3.0)
    assert hb.custom_mode == NavState.HOLD.custom_mode and hb.base_mode & 128
    after = two.fresh("LOCAL_POSITION_NED")
    drift = math.dist((before.x, before.y, before.z), (after.x, after.y, after.z))
    assert drift < 0.05, f"vehicle 2 moved {drift:.3f} m"
    acks = one.command_acks(1, mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
    assert acks and acks[0].result == OK  # vehicle 1 still answers

    proc.stop()
    stats = json.loads((tmp_path / "run" / "bridge_stats.json").read_text())["vehicles"]
    c1 = stats["L1"]["counters"]
    assert stats["L1"]["problems"] > sent // 4, (sent, stats["L1"])
    assert c1.get("rx_bad_frame", 0) > 0 and c1.get("rx_truncated", 0) > 0
    assert sum(v for k, v in c1.items() if k.startswith("setpoint_")) > 0
    assert stats["L2"]["problems"] == 0, stats["L2"]
