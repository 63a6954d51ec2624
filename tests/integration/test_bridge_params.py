"""A ground station's parameter traffic against a bridge process, with pymavlink.

QGroundControl and MAVProxy pull the whole list (QGC wants ``_HASH_CHECK`` first), PX4 encodes
INT32 values bytewise, PARAM_SET is echoed, and a parameter set this way changes what the
vehicle does.
"""

from __future__ import annotations

import math
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.params import wire_to_int32
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import wait_standby, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

NAN = math.nan


def _pull_list(client, sysid, timeout=30.0):
    client.drain(0.1)
    client.send(mavlink.MAVLink_param_request_list_message(sysid, 1))
    values, first, count = {}, None, None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (count is None or len(values) < count + 1):
        msg = client.wait_for("PARAM_VALUE", 2.0, keep=False)
        if msg is None:
            continue
        first = first or msg.param_id
        count = msg.param_count
        if msg.param_id == "_HASH_CHECK":
            values["_hash"] = msg
        else:
            values[msg.param_index] = msg
    return first, count, values


def test_ground_station_pulls_the_whole_list(tmp_path, bridges):
    fleet = write_fleet(tmp_path, n=2)
    bridges(fleet, "--realtime")
    client = fleet.client(1)  # vehicle 2: its MAV_SYS_ID must say so
    assert client.heartbeat_state(2, 10.0) is not None
    first, count, values = _pull_list(client, 2)
    assert first == "_HASH_CHECK"
    assert count is not None and count > 60
    assert sorted(k for k in values if k != "_hash") == list(range(count))
    by_name = {m.param_id: m for k, m in values.items() if k != "_hash"}
    ints = {n: m for n, m in by_name.items() if m.param_type == mavlink.MAV_PARAM_TYPE_INT32}
    assert wire_to_int32(ints["MAV_SYS_ID"].param_value) == 2
    assert wire_to_int32(ints["SYS_AUTOSTART"].param_value) == 10040
    assert wire_to_int32(ints["COM_OBL_RC_ACT"].param_value) == 0
    # bytewise, not cast: a C-cast 2 would read back as a float 2.0
    assert by_name["MAV_SYS_ID"].param_value != 2.0
    assert math.isclose(by_name["COM_OF_LOSS_T"].param_value, 1.0)
    assert math.isclose(by_name["MPC_TILTMAX_AIR"].param_value, 45.0, rel_tol=1e-6)
    hash_before = struct.pack("<f", values["_hash"].param_value)

    client.send(mavlink.MAVLink_param_request_read_message(2, 1, b"MPC_XY_CRUISE", -1))
    read = client.wait_for(
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_CRUISE", 5.0
    )
    assert read is not None and math.isclose(read.param_value, 5.0)

    set_msg = mavlink.MAVLink_param_set_message(2, 1, b"MPC_XY_CRUISE", 3.5, 9)
    client.send(set_msg)
    echo = client.wait_for(
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_CRUISE", 5.0
    )
    assert echo is not None and math.isclose(echo.param_value, 3.5)
    _, _, again = _pull_list(client, 2)
    assert struct.pack("<f", again["_hash"].param_value) != hash_before


def test_param_set_changes_the_takeoff_altitude(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client(0)
    assert client.heartbeat_state(1, 10.0) is not None
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1.2, 9))
    echo = client.wait_for(
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT", 5.0
    )
    assert echo is not None and math.isclose(echo.param_value, 1.2, rel_tol=1e-6)
    assert wait_standby(client, 1)
    assert client.command_acks(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == 0
    assert client.command_acks(1, mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0].result == 0
    heights = []
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        lpn = client.wait_for("LOCAL_POSITION_NED", 2.0, keep=False)
        if lpn is not None:
            heights.append(-lpn.z)
        if len(heights) > 60 and max(abs(h - 1.2) for h in heights[-60:]) < 0.05:
            break  # settled for 2 s (LOCAL_POSITION_NED streams at 30 Hz)
    assert heights, "no LOCAL_POSITION_NED"
    assert abs(heights[-1] - 1.2) < 0.12
    assert max(heights) < 1.2 + 0.35  # it never went on to the default 2.5 m
