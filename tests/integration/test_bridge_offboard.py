"""PX4's offboard rules through a bridge process: the gate, the double ack, the loss failsafe.

The failsafe timing is measured on the wall clock against a 20 Hz HEARTBEAT (requested with
SET_MESSAGE_INTERVAL, as a client may): the mode must not leave OFFBOARD before COM_OF_LOSS_T
and must have left it 0.6 s after (ticks are 10 ms; the margin is for a loaded shared machine).
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.params import int32_to_wire
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import wait_standby, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

NAN = math.nan
OK = mavlink.MAV_RESULT_ACCEPTED
LATER = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
POSITION_ONLY = 0x0DF8


def _airborne(client, sysid=1, altitude=2.2, timeout=30.0):
    assert wait_standby(client, sysid)
    assert client.command_acks(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == OK
    assert client.command_acks(sysid, mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0].result == OK
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lpn = client.wait_for("LOCAL_POSITION_NED", 1.0, keep=False)
        if lpn is not None and -lpn.z > altitude:
            hb = client.heartbeat_state(sysid, 3.0)
            if hb is not None and hb.custom_mode == NavState.HOLD.custom_mode:
                return client.wait_for("LOCAL_POSITION_NED", 1.0, keep=False)
    raise AssertionError("never reached the takeoff altitude in Hold")


def _hold_here(client, lpn, sysid=1):
    client.setpoint(sysid, POSITION_ONLY, (lpn.x, lpn.y, lpn.z) + (NAN,) * 8)


def _fast_heartbeat(client, sysid=1):
    acks = client.command_acks(
        sysid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 50_000
    )
    assert acks and acks[0].result == OK


def test_offboard_gate_double_ack_and_heartbeat(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    lpn = _airborne(client)

    acks = client.set_mode(1, 6, 0, n=2)
    assert [a.result for a in acks] == [OK, LATER]  # receiver's ACCEPTED, then the verdict
    text = client.wait_for(
        lambda m: m.get_type() == "STATUSTEXT" and "not available" in m.text, 3.0
    )
    assert text is not None and "OFFBOARD" in text.text
    for _ in range(2):
        assert client.heartbeat_state(1, 3.0).custom_mode == NavState.HOLD.custom_mode

    _hold_here(client, lpn)  # one setpoint, then the switch
    acks = client.set_mode(1, 6, 0, n=2)
    assert [a.result for a in acks] == [OK, OK]
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        _hold_here(client, lpn)
        hb = client.heartbeat_state(1, 0.2)
        if hb is not None and hb.custom_mode == NavState.OFFBOARD.custom_mode:
            assert hb.base_mode == 0x91 and hb.system_status == mavlink.MAV_STATE_ACTIVE
            break
    else:
        raise AssertionError("heartbeat never showed OFFBOARD")


def _fly_offboard_then_stop(client, lpn, seconds=2.0):
    _fast_heartbeat(client)
    _hold_here(client, lpn)
    client.set_mode(1, 6, 0, n=2)
    deadline = time.monotonic() + seconds
    in_offboard = False
    while time.monotonic() < deadline or not in_offboard:
        _hold_here(client, lpn)
        last = time.monotonic()
        hb = client.heartbeat_state(1, 0.05)
        in_offboard = in_offboard or (
            hb is not None and hb.custom_mode == NavState.OFFBOARD.custom_mode
        )
        assert time.monotonic() < deadline + 5.0, "never entered OFFBOARD"
    return last


def _first_mode_change(client, since, timeout=5.0):
    """(first HEARTBEAT not in OFFBOARD, seconds after ``since``, STATUSTEXTs seen meanwhile)."""
    texts = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = client.recv(0.5)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == 1
            and msg.custom_mode != NavState.OFFBOARD.custom_mode
        ):
            return msg, time.monotonic() - since, texts
    raise AssertionError("mode never left OFFBOARD")


def test_offboard_loss_returns_within_com_of_loss_t_and_lands(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    lpn = _airborne(client)
    last = _fly_offboard_then_stop(client, lpn)
    hb, after, texts = _first_mode_change(client, last)
    assert 0.9 <= after <= 1.0 + 0.6, f"left OFFBOARD {after:.2f} s after the last setpoint"
    assert hb.custom_mode == 0x05040000  # AUTO.RTL
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    assert any("offboard" in t for t in texts), texts
    deadline = time.monotonic() + 30.0  # near home: Return lands there and disarms
    while time.monotonic() < deadline:
        hb = client.heartbeat_state(1, 1.0)
        if hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            break
    else:
        raise AssertionError("never landed and disarmed")
    lpn = client.wait_for("LOCAL_POSITION_NED", 2.0, keep=False)
    assert abs(lpn.z) < 0.05 and math.hypot(lpn.x, lpn.y) < 0.3


def test_com_obl_rc_act_changes_the_loss_action(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    set_land = mavlink.MAVLink_param_set_message(
        1, 1, b"COM_OBL_RC_ACT", int32_to_wire(4), mavlink.MAV_PARAM_TYPE_INT32
    )
    client.send(set_land)
    assert client.wait_for(lambda m: m.get_type() == "PARAM_VALUE", 5.0) is not None
    lpn = _airborne(client)
    last = _fly_offboard_then_stop(client, lpn)
    hb, after, _ = _first_mode_change(client, last)
    assert hb.custom_mode == NavState.LAND.custom_mode, hex(hb.custom_mode)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL and after <= 1.6


def test_refused_setpoints_get_a_statustext_and_do_not_count_as_proof_of_life(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    assert client.heartbeat_state(1, 10.0) is not None
    zeros = (NAN,) * 6 + (0.0, 0.0, 0.0, NAN, NAN)
    client.setpoint(1, 3135 | 0x200, zeros)  # acceleration flagged as force
    force = client.wait_for(
        lambda m: m.get_type() == "STATUSTEXT" and "force not supported" in m.text, 3.0
    )
    client.setpoint(1, 3135, zeros, frame=7)  # LOCAL_OFFSET_NED: not accepted by PX4
    frame = client.wait_for(
        lambda m: m.get_type() == "STATUSTEXT" and "coordinate frame 7" in m.text, 3.0
    )
    assert force is not None and frame is not None
    time.sleep(0.5)  # only refused setpoints so far: offboard cannot be armed into
    acks = client.set_mode(1, 6, 0, n=2)
    assert [a.result for a in acks] == [OK, OK]  # disarmed: PX4 lets you select it
    arm = client.command_acks(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert arm[0].result == LATER
