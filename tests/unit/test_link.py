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
    assert s.link_timeout_s == 5.0 and _link({"link_timeout_s": 2}).link_timeout_s == 2.0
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
        ({"link_timeout_s": 0.1}, "link.link_timeout_s"),
        ({"link_timeout_s": "long"}, "link.link_timeout_s"),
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


# -- the receive path: latch, signatures, clock (bytes in, no socket, explicit arrival times) --

AP = ("127.0.0.1", 14580)
ATTACKER = ("127.0.0.1", 40000)
KEY = bytes(range(32))


def _sender(system=3, component=1, key=None):
    """An encoder standing for one MAVLink sender (the autopilot, or someone forging it)."""
    from companion.link.connection import MavlinkConnection

    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = MavlinkConnection._signing_now()
    return mav


def _hb(mav, mode=None, autopilot=mavlink.MAV_AUTOPILOT_PX4):
    from companion.link.px4 import Px4Mode

    custom = (mode or Px4Mode.OFFBOARD).custom_mode
    msg = mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, autopilot, 0x9D, custom, mavlink.MAV_STATE_ACTIVE
    )
    return msg.pack(mav)


def _lpn(mav, ms, x=0.0):
    return mav.local_position_ned_encode(ms, x, 0.0, -1.0, 0.0, 0.0, 0.0).pack(mav)


def _ack(mav, command=mavlink.MAV_CMD_COMPONENT_ARM_DISARM):
    return mav.command_ack_encode(command, mavlink.MAV_RESULT_ACCEPTED).pack(mav)


def _autopilot(key=None, timeout_s=5.0, scheme="udpin"):
    from companion import frames
    from companion.link.connection import MavlinkConnection
    from companion.link.px4 import Px4Autopilot

    link = MavlinkConnection(
        LinkUrl(scheme, "127.0.0.1", 9), 3, signing_key=key, link_timeout_s=timeout_s
    )
    return Px4Autopilot(link, 3, local_frame=frames.LocalFrame((0.0, 0.0, 0.0)))


def test_the_first_autopilot_heartbeat_latches_and_everything_else_is_dropped_by_reason():
    from companion.link.px4 import Px4Mode

    ap, real = _autopilot(), _sender()
    assert ap.ingest(_lpn(real, 100), AP, at=1.0) == 0  # nothing latched yet
    assert (
        ap.ingest(_hb(_sender(component=191), autopilot=mavlink.MAV_AUTOPILOT_INVALID), AP, at=1.0)
        == 0
    )  # not an AP
    assert ap.link.peer is None
    assert ap.ingest(_hb(real), AP, at=1.0) == 1
    assert ap.link.peer.address == AP and ap.link.peer.component == 1
    assert ap.ingest(_hb(_sender(), Px4Mode.HOLD), ATTACKER, at=1.1) == 0
    assert ap.ingest(_ack(_sender()), ATTACKER, at=1.1) == 0
    assert ap.ingest(_hb(_sender(system=4), Px4Mode.HOLD), AP, at=1.1) == 0
    assert ap.ingest(_hb(_sender(component=2), Px4Mode.HOLD), AP, at=1.1) == 0
    assert ap.ingest(b"\xfd\x09junk" * 20, AP, at=1.1) == 0
    assert ap.telemetry.mode is Px4Mode.OFFBOARD  # no forged mode got in
    dropped = ap.link.counters.dropped
    assert dropped["unlatched"] == 2 and dropped["foreign_address"] == 2
    assert dropped["foreign_system"] == 1 and dropped["foreign_component"] == 1
    assert dropped["bad_data"] >= 1
    assert ap.ingest(_lpn(real, 200), AP, at=1.2) == 1 and ap.state.time_boot_ms == 200


def test_the_transport_sheds_other_addresses_until_the_autopilot_falls_silent():
    ap, real = _autopilot(timeout_s=2.0), _sender()
    latch = ap.link.latch
    assert latch.admits_address(ATTACKER, now=0.0)  # nothing latched: parse and judge it
    ap.ingest(_hb(real), AP, at=10.0)
    assert latch.admits_address(AP, now=11.0)
    assert not latch.admits_address(ATTACKER, now=11.9)
    assert ap.link.counters.dropped["foreign_address"] == 1
    assert latch.admits_address(ATTACKER, now=12.0)  # silent for the link timeout


def test_relatch_only_after_the_link_timeout_and_only_to_an_autopilot():
    from companion.link.px4 import Px4Mode

    ap, real, other = _autopilot(timeout_s=2.0), _sender(), _sender()
    ap.ingest(_hb(real), AP, at=10.0)
    ap.ingest(_lpn(real, 5000), AP, at=10.0)
    assert ap.ingest(_hb(other, Px4Mode.HOLD), ATTACKER, at=11.5) == 0  # still latched
    assert ap.ingest(_lpn(other, 5100), ATTACKER, at=12.5) == 0  # silent, but not a heartbeat
    assert ap.link.peer.address == AP
    assert ap.ingest(_hb(other, Px4Mode.HOLD), ATTACKER, at=12.5) == 1
    assert ap.link.peer.address == ATTACKER and ap.link.counters.latches == 2
    assert ap.ingest(_hb(real), AP, at=12.6) == 0  # the old address is now the foreign one
    assert ap.telemetry.mode is Px4Mode.HOLD


def test_with_signing_every_autopilot_message_must_be_signed_heartbeat_included():
    from companion.link.px4 import Px4Mode

    ap = _autopilot(key=KEY)
    assert ap.ingest(_hb(_sender()), AP, at=1.0) == 0  # unsigned heartbeat: no latch
    assert ap.ingest(_hb(_sender(key=bytes(32))), AP, at=1.0) == 0  # wrong key
    assert ap.link.peer is None
    signed = _sender(key=KEY)
    assert ap.ingest(_hb(signed), AP, at=1.1) == 1 and ap.link.peer.address == AP
    assert ap.ingest(_hb(_sender(), Px4Mode.HOLD), AP, at=1.2) == 0  # unsigned, right address
    assert ap.telemetry.mode is Px4Mode.OFFBOARD
    d = ap.link.counters.dropped
    assert d["unsigned"] == 2 and d["bad_signature"] == 1


def test_a_forged_signature_cannot_poison_the_replay_window():
    """pymavlink records a stream's timestamp before checking the signature; the guard undoes
    it, so a bogus frame stamped far in the future does not make genuine frames 'old'."""
    ap, forger = _autopilot(key=KEY), _sender(key=bytes(32))
    forger.signing.timestamp = 2**47
    assert ap.ingest(_hb(forger), AP, at=1.0) == 0
    assert ap.ingest(_hb(_sender(key=KEY)), AP, at=1.1) == 1


def test_a_truncated_datagram_does_not_eat_the_next_one():
    ap, real = _autopilot(), _sender()
    frame = _hb(real)
    assert ap.ingest(frame[:7], ATTACKER, at=1.0) == 0
    assert ap.ingest(frame, AP, at=1.0) == 1


def _flying(ap, real, t0_ms=10_000, at=100.0):
    ap.ingest(_hb(real), AP, at=at)
    for k in range(5):
        ap.ingest(_lpn(real, t0_ms + 20 * k), AP, at=at + 0.02 * k)
    return t0_ms + 80, at + 0.08


def test_a_forged_clock_jump_moves_nothing():
    ap, real = _autopilot(), _sender()
    last_ms, at = _flying(ap, real)
    assert ap.ingest(_lpn(real, 0xFFFFFFF0, x=50.0), AP, at=at + 0.01) == 1  # admitted, ...
    assert ap.state.time_boot_ms == last_ms and ap.state.position[1] == 0.0  # ... no effect
    assert ap.ingest(_lpn(real, 10, x=50.0), AP, at=at + 0.02) == 1  # backwards, no silence
    assert ap.state.time_boot_ms == last_ms
    d = ap.link.counters.dropped
    assert d["time_forward"] == 1 and d["time_backward"] == 1
    assert not ap.rebooted
    ap.ingest(_lpn(real, last_ms + 20), AP, at=at + 0.03)
    assert ap.state.time_boot_ms == last_ms + 20  # the real stream goes on


def test_reordering_is_tolerated_but_never_replaces_a_newer_state():
    ap, real = _autopilot(), _sender()
    last_ms, at = _flying(ap, real)
    ap.ingest(_lpn(real, last_ms - 40, x=9.0), AP, at=at + 0.01)
    assert ap.state.time_boot_ms == last_ms and ap.link.counters.dropped["reordered"] == 1
    att = real.attitude_encode(last_ms + 5, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0).pack(real)
    ap.ingest(att, AP, at=at + 0.01)  # another stream stamped a little later is no jump
    ap.ingest(_lpn(real, last_ms + 1), AP, at=at + 0.02)
    assert ap.state.time_boot_ms == last_ms + 1


def test_a_long_outage_continues_the_clock_but_a_backward_jump_after_silence_is_a_reboot():
    ap, real = _autopilot(timeout_s=3.0), _sender()
    last_ms, at = _flying(ap, real)
    ap.ingest(_lpn(real, last_ms + 10_000), AP, at=at + 10.0)  # 10 s outage: the same clock
    assert ap.state.time_boot_ms == last_ms + 10_000 and not ap.rebooted
    ap.ingest(_lpn(real, 1_500), AP, at=at + 14.0)  # silent 4 s, back at 1.5 s since boot
    assert ap.rebooted and ap.link.counters.reboots == 1
    assert ap.state.time_boot_ms == 1_500


def test_a_clock_rejected_for_the_link_timeout_restarts_as_a_reboot():
    ap, real = _autopilot(timeout_s=3.0), _sender()
    last_ms, at = _flying(ap, real)
    ap.ingest(_lpn(real, 200), AP, at=at + 0.5)  # a quick reboot: backwards, no silence yet
    assert not ap.rebooted and ap.state.time_boot_ms == last_ms
    ap.ingest(_lpn(real, 3_300), AP, at=at + 3.1)
    assert ap.rebooted and ap.state.time_boot_ms == 3_300


def test_a_reboot_stops_the_mission_clock():
    from companion.flight import FlightDirector
    from companion.settings import LinkSettings

    ap, real = _autopilot(timeout_s=3.0), _sender()
    clock = MissionClock(lockstep=True, start_at_autopilot_s=5.0)
    director = FlightDirector(ap, LinkSettings(), clock, duration_s=30.0, control_rate_hz=50.0)
    last_ms, at = _flying(ap, real)
    assert director.mission_time() == pytest.approx(last_ms / 1000 - 5.0)
    ap.ingest(_lpn(real, 0xFFFFFFF0), AP, at=at + 4.0)  # after silence: a new timeline ...
    assert ap.rebooted and director.mission_time() is None  # ... on which nothing is flown


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_unknown_message_ids_are_dropped_even_though_pymavlink_cannot_check_them(key):
    """pymavlink passes an id it has no CRC extra for through unchecked, signature or not."""
    ap, real = _autopilot(key=key), _sender(key=key)
    ap.ingest(_hb(real), AP, at=1.0)
    frame = bytearray(_hb(_sender()))
    frame[7:10] = (59392).to_bytes(3, "little")  # no such message in the common dialect
    assert ap.ingest(bytes(frame), AP, at=1.1) == 0
    assert ap.link.counters.dropped == {"unknown_message": 1}


def test_a_reboot_in_flight_hands_the_vehicle_to_hold_and_ends_once_landed():
    import asyncio

    from companion.clock import Pacer
    from companion.flight import FlightDirector, FlightPhase
    from companion.link.px4 import Px4Mode
    from companion.settings import LinkSettings

    sent = []

    class Capture:
        dropped, received_from, received_monotonic = 0, None, 0.0

        def send(self, data):
            sent.extend(mavlink.MAVLink(None).parse_buffer(data) or [])

        def close(self):
            pass

    ap, real = _autopilot(timeout_s=3.0), _sender()
    ap.link._transport = Capture()
    ap.pacer = Pacer(lockstep=False, poll_s=0.001)
    clock = MissionClock(lockstep=True, start_at_autopilot_s=5.0)
    director = FlightDirector(ap, LinkSettings(), clock, duration_s=30.0, control_rate_hz=50.0)
    _, at = _flying(ap, real)
    director.phase = FlightPhase.FLYING

    async def scenario():
        flight = asyncio.create_task(director._fly())
        await asyncio.sleep(0.01)
        assert director.phase is FlightPhase.FLYING and not sent
        ap.ingest(_lpn(real, 800), AP, at=at + 4.0)  # back at 0.8 s after 4 s of silence
        async with asyncio.timeout(5):
            while not any(m.get_type() == "COMMAND_LONG" for m in sent):
                await asyncio.sleep(0.001)
        ap.ingest(_hb(real, Px4Mode.HOLD), AP, at=at + 4.1)
        async with asyncio.timeout(5):
            while director.phase is not FlightPhase.AUTOPILOT:
                await asyncio.sleep(0.001)
        disarmed = real.heartbeat_encode(2, 12, 0x1D, Px4Mode.HOLD.custom_mode, 3).pack(real)
        landed = real.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_ON_GROUND).pack(real)
        ap.ingest(disarmed + landed, AP, at=at + 4.2)
        async with asyncio.timeout(5):
            return await flight

    assert asyncio.run(scenario()) is FlightPhase.DONE
    command = next(m for m in sent if m.get_type() == "COMMAND_LONG")
    assert command.command == mavlink.MAV_CMD_DO_SET_MODE
    assert (command.param2, command.param3) == Px4Mode.HOLD.value


def test_a_gap_the_reader_missed_is_confirmed_by_the_messages_after_it():
    """A lockstep simulation can run seconds ahead while a starved companion reads nothing:
    three consecutive messages on the new clock are accepted (no reboot); one alone is not."""
    ap, real = _autopilot(), _sender()
    last_ms, at = _flying(ap, real)
    for k in range(3):
        ap.ingest(_lpn(real, last_ms + 10_000 + 20 * k), AP, at=at + 0.1 + 0.001 * k)
        assert ap.state.time_boot_ms == (last_ms if k < 2 else last_ms + 10_040)
    c = ap.link.counters
    assert c.dropped["time_forward"] == 2 and c.resyncs == 1 and not ap.rebooted
    ap.ingest(_lpn(real, 0xFFFFFFF0), AP, at=at + 0.2)  # alone, then the clock goes on
    ap.ingest(_lpn(real, last_ms + 10_060), AP, at=at + 0.21)
    ap.ingest(_lpn(real, 0xFFFFFFF0), AP, at=at + 0.22)
    ap.ingest(_lpn(real, 0xFFFFFFF0 + 5), AP, at=at + 0.23)
    assert ap.state.time_boot_ms == last_ms + 10_060 and c.resyncs == 1
