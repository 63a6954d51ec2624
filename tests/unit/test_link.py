"""The companion's link layer without an autopilot: URLs, PX4 modes, setpoint encoding."""

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.clock import MissionClock
from companion.config import ConfigError, parse_fleet_config
from companion.link.px4 import (
    ACCELERATION_YAW_RATE_MASK,
    Px4Mode,
    yaw_rate_from_attitude,
)
from companion.link.url import LinkError, LinkUrl, parse_link_url
from companion.settings import AutopilotAction, StartRule, parse_link_section
from tests.conftest import minimal_fleet


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("udpin://0.0.0.0:14541", LinkUrl("udpin", "0.0.0.0", 14541)),
        ("udp:127.0.0.1:14550", LinkUrl("udpin", "127.0.0.1", 14550)),
        ("udpout:10.0.0.2:14580", LinkUrl("udpout", "10.0.0.2", 14580)),
        ("serial:/dev/ttyAMA0:921600", LinkUrl("serial", device="/dev/ttyAMA0", baud=921600)),
        ("serial:/dev/ttyTHS1", LinkUrl("serial", device="/dev/ttyTHS1", baud=921600)),
    ],
)
def test_link_urls(text, expected):
    assert parse_link_url(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "udpin",
        "udpin:host",
        "udpin:h:0",
        "udpin:h:70000",
        "tcp:1.2.3.4:5760",
        "serial:",
        "serial:/dev/x:fast",
    ],
)
def test_bad_link_urls_are_one_line(text):
    with pytest.raises(LinkError) as err:
        parse_link_url(text)
    assert "\n" not in str(err.value)


# pymavlink's decoder has no name for AUTO.READY; every other mode must agree with it.
@pytest.mark.parametrize("mode", [m for m in Px4Mode if m not in (Px4Mode.UNKNOWN, Px4Mode.READY)])
def test_px4_modes_match_pymavlinks_decoder(mode):
    name = mavutil.interpret_px4_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.custom_mode)
    assert Px4Mode.decode(mode.custom_mode) is mode
    expected = {"HOLD": "LOITER"}.get(mode.name, mode.name)
    assert expected in name


def test_known_custom_modes_from_a_real_px4():
    assert Px4Mode.OFFBOARD.custom_mode == 393216
    assert Px4Mode.HOLD.custom_mode == 50593792
    assert Px4Mode.TAKEOFF.custom_mode == 33816576
    assert Px4Mode.LAND.custom_mode == 100925440
    assert Px4Mode.decode(0x05040000) is Px4Mode.RTL


def test_acceleration_setpoint_goes_out_in_ned_with_the_yaw_rate_mask():
    from companion.link.connection import MavlinkConnection
    from companion.link.px4 import Px4Autopilot

    sent = []

    class Capture:
        dropped = 0

        def send(self, data):
            sent.append(data)

        def close(self):
            pass

    link = MavlinkConnection(LinkUrl("udpout", "127.0.0.1", 9), 3)
    link._transport = Capture()
    ap = Px4Autopilot(link, target_system=3)
    ap.send_acceleration(np.array([1.0, 2.0, 3.0]), 0.5, time_boot_ms=12345)
    decoder = mavlink.MAVLink(None)
    (msg,) = decoder.parse_buffer(sent[0])
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.afx, msg.afy, msg.afz) == (2.0, 1.0, -3.0)  # ENU -> NED
    assert msg.yaw_rate == -0.5  # about up -> about down
    assert msg.type_mask == ACCELERATION_YAW_RATE_MASK == 0x043F
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert msg.time_boot_ms == 12345 and msg.target_system == 3 and msg.target_component == 1
    assert math.isnan(msg.x) and math.isnan(msg.yaw)
    assert msg.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


def test_yaw_rate_from_attitude_uses_the_euler_kinematics():
    class Att:
        roll, pitch, rollspeed, pitchspeed, yawspeed = 0.0, 0.0, 0.0, 0.0, 0.3

    assert yaw_rate_from_attitude(Att) == pytest.approx(-0.3)  # NED body z is down
    Att.roll, Att.pitchspeed = 0.5, 0.2
    expected = -(0.2 * math.sin(0.5) + 0.3 * math.cos(0.5))
    assert yaw_rate_from_attitude(Att) == pytest.approx(expected)


def test_mission_clock_rules():
    c = MissionClock(lockstep=True, start_at_autopilot_s=5.0)
    assert c.mission_time(4000, received_monotonic=0.0) == pytest.approx(-1.0)
    assert c.mission_time(17500, received_monotonic=0.0) == pytest.approx(12.5)
    assert MissionClock(lockstep=False).mission_time(1000, 0.0) is None
    assert not MissionClock(lockstep=False).started


def _link(table):
    data = minimal_fleet()
    data["link"] = table
    return parse_link_section(parse_fleet_config(data))


def test_link_section_defaults_and_values():
    s = _link({})
    assert s.offboard_loss_action is AutopilotAction.HOLD and s.start is StartRule.AUTOPILOT_CLOCK
    s = _link({"offboard_loss_action": "land", "start": "command", "signing_key": "ab" * 32})
    assert s.offboard_loss_action is AutopilotAction.LAND and s.signing_key == bytes([0xAB]) * 32


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"offboard_loss_action": "explode"}, "link.offboard_loss_action"),
        ({"signing_key": "xyz"}, "link.signing_key"),
        ({"signing_key": "ab"}, "32-byte"),
        ({"start": "soon"}, "link.start"),
        ({"heartbeat_timeout_s": -1}, "link.heartbeat_timeout_s"),
        ({"signing_key_file": "/nonexistent/key"}, "cannot read"),
        ({"hearbeat_timeout_s": 3}, "unknown key"),
    ],
)
def test_bad_link_sections(table, needle):
    with pytest.raises(ConfigError, match=needle):
        _link(table)


def test_world_readable_key_file_is_refused(tmp_path):
    key = tmp_path / "fleet.key"
    key.write_text("cd" * 32)
    key.chmod(0o644)
    with pytest.raises(ConfigError, match="world-readable"):
        _link({"signing_key_file": str(key)})
    key.chmod(0o600)
    assert _link({"signing_key_file": str(key)}).signing_key == bytes([0xCD]) * 32
