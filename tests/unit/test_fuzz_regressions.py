"""Inputs the fuzzers of tests/fuzz/ crashed the code with, as plain tests of the fixed
behaviour (the crash inputs themselves are ``tests/fuzz/corpus/*/regress-*``; docs/fuzzing.md).
"""

from __future__ import annotations

import json
import math
import os

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.bus import parse_mqtt_section
from companion.bus.messages import CommandError, parse_command
from companion.config import ConfigError, parse_fleet_config
from companion.link.connection import MavlinkConnection
from companion.link.px4 import Px4Autopilot
from companion.link.url import parse_link_url
from companion.mesh.settings import parse_mesh_section
from companion.recorder import parse_recorder_section
from companion.settings import parse_link_section
from sitl_bridge.autopilot import signing
from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.link import Link
from sitl_bridge.config import load_simulation_config
from tests.conftest import minimal_fleet

AUTOPILOT = ("127.0.0.1", 14580)


def _heartbeat():
    """The autopilot's first HEARTBEAT: the link latches it before it admits anything else."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0x1D, 0, 3, 3
    )


def _autopilot_fed(messages) -> Px4Autopilot:
    """A Px4Autopilot whose whole receive path (latch, clock rules, telemetry) took ``messages``
    from the autopilot's address, after its first HEARTBEAT (no socket)."""
    link = MavlinkConnection(parse_link_url("udpin://0.0.0.0:14540"), 1)
    ap = Px4Autopilot(link, 1, local_frame=frames.LocalFrame((0.0, 0.0, 0.0)))
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for msg in [_heartbeat(), *messages]:
        ap.ingest(msg.pack(tx), AUTOPILOT)
    return ap


def test_attitude_with_nan_rates_leaves_the_state_finite():
    """fuzz_mavlink: an ATTITUDE with NaN yawspeed made the state's yaw rate NaN, which the
    control law and the mesh would then have flown on. The last good attitude is kept."""
    good = mavlink.MAVLink_attitude_message(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.2)
    ap = _autopilot_fed(
        [
            good,
            mavlink.MAVLink_attitude_message(1010, 0.0, 0.0, 0.5, 0.0, 0.0, math.nan),
            mavlink.MAVLink_attitude_message(1015, math.inf, 0.0, math.nan, 0.0, 0.0, 0.0),
            mavlink.MAVLink_local_position_ned_message(1020, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        ]
    )
    state = ap.state
    assert state is not None and state.time_boot_ms == 1020
    assert math.isfinite(state.yaw) and math.isfinite(state.yaw_rate)
    assert state.yaw_rate == pytest.approx(-0.2)
    assert state.yaw == pytest.approx(frames.yaw_ned_to_enu(0.5))


@pytest.mark.parametrize("key", ["at_unix", "at_s"])
def test_a_time_beyond_any_float_is_a_one_line_command_error(key):
    """fuzz_command: a JSON integer too large for a float raised OverflowError from
    math.isfinite, which the bus does not catch."""
    kind = "start" if key == "at_unix" else "formation"
    body = f'{{"command": "{kind}", "formation": "ring", "{key}": {"9" * 400}, "id": 3}}'
    if kind == "start":
        body = body.replace('"formation": "ring", ', "")
    with pytest.raises(CommandError) as err:
        parse_command(body.encode(), formations=("ring",), fleet_wide=False, received_unix=1e9)
    assert str(err.value) == f"{key}: expected a number of seconds, got a number"
    assert err.value.id == 3


def test_a_large_but_finite_integer_time_is_still_range_checked():
    payload = json.dumps({"command": "formation", "formation": "ring", "at_s": 10**300}).encode()
    with pytest.raises(CommandError, match=r"at_s: .* is out of range"):
        parse_command(payload, formations=("ring",), fleet_wide=False, received_unix=1e9)


# -- files a fleet file names (fuzz_fleet_file's sandbox) --------------------------------------

SECTIONS = {
    "link": ("signing_key_file", parse_link_section),
    "mesh": ("key_file", parse_mesh_section),
    "sitl": ("signing_key_file", load_simulation_config),
}


def _fleet_naming(section: str, key: str, value: str):
    data = minimal_fleet()
    data[section] = {key: value}
    if section == "mqtt":
        data[section] |= {"url": "mqtt://127.0.0.1:1883", "username": "op"}
    return parse_fleet_config(data)


@pytest.fixture
def odd_files(tmp_path):
    """The files that made the loaders raise, hang or read forever."""
    (tmp_path / "key.bin").write_bytes(bytes(range(128, 192)))
    (tmp_path / "key.big").write_bytes(b"c3" * 40_000)
    for name in ("key.bin", "key.big"):
        (tmp_path / name).chmod(0o600)
    os.mkfifo(tmp_path / "fifo", 0o600)
    (tmp_path / "zero").symlink_to("/dev/zero")
    (tmp_path / "dir").mkdir()
    return tmp_path


@pytest.mark.parametrize("section", sorted(SECTIONS))
@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("fifo", "is not a regular file"),
        ("zero", "is not a regular file"),
        ("dir", "is not a regular file"),
        ("key.big", "is larger than 4096 bytes"),
        ("missing", "cannot read"),
    ],
)
def test_a_key_file_that_is_no_small_regular_file_is_one_line(odd_files, section, name, needle):
    """A FIFO blocked the loaders forever, /dev/zero made them read until memory ran out."""
    key, parse = SECTIONS[section]
    config = _fleet_naming(section, key, str(odd_files / name))
    with pytest.raises(ConfigError) as err:
        parse(config)
    message = str(err.value)
    assert needle in message and f"{section}.{key}" in message and "\n" not in message


def test_a_binary_link_signing_key_file_is_a_config_error(odd_files):
    """read_text raised UnicodeDecodeError (not an OSError) out of parse_link_section."""
    config = _fleet_naming("link", "signing_key_file", str(odd_files / "key.bin"))
    with pytest.raises(ConfigError, match=r"link\.signing_key_file: expected 64 hexadecimal"):
        parse_link_section(config)


PATH_KEYS = [
    ("recorder", "dir", parse_recorder_section),
    ("mesh", "key_file", parse_mesh_section),
    ("sitl", "signing_key_file", load_simulation_config),
    ("link", "signing_key_file", parse_link_section),
    ("mqtt", "password_file", parse_mqtt_section),
    ("mqtt", "ca_file", parse_mqtt_section),
]


@pytest.mark.parametrize(("section", "key", "parse"), PATH_KEYS)
def test_a_path_with_a_nul_character_is_a_config_error(section, key, parse):
    """TOML's "\\u0000" gave ValueError from os.stat in [mqtt] and was accepted as a log folder."""
    config = _fleet_naming(section, key, "a\0b")
    with pytest.raises(ConfigError, match=rf"^{section}\.{key}: contains a NUL character$"):
        parse(config)


@pytest.mark.parametrize(
    ("section", "key", "parse"),
    [
        ("recorder", "dir", parse_recorder_section),
        ("mesh", "key_file", parse_mesh_section),
        ("sitl", "signing_key_file", load_simulation_config),
        ("link", "signing_key_file", parse_link_section),
        ("mqtt", "password_file", parse_mqtt_section),
    ],
)
def test_a_home_folder_of_no_user_is_a_config_error(section, key, parse):
    """Path.expanduser raises RuntimeError for ``~nosuchuser``."""
    config = _fleet_naming(section, key, "~nosuchuser-quadfleet/k")
    with pytest.raises(ConfigError, match=rf"{section}\.{key}: cannot expand .*no such user"):
        parse(config)


# -- MAVLink signing: a forged frame must not block the genuine stream ------------------------

KEY = bytes(range(32))


def _signed(key: bytes, timestamp: int, msg) -> bytes:
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.signing.secret_key, tx.signing.sign_outgoing = key, True
    tx.signing.timestamp = timestamp
    return msg.pack(tx)


def _forgery_then_genuine(now: int) -> list[bytes]:
    pos = mavlink.MAVLink_local_position_ned_message
    return [
        _signed(KEY, now + 1, pos(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
        _signed(bytes(32), now + 10**15, pos(1010, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0)),  # no key
        _signed(KEY, now + 2, pos(1020, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
        _signed(KEY, now + 2, pos(1030, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # a replay of + 2
    ]


def test_a_forged_signed_frame_does_not_block_the_companions_link():
    """pymavlink records a stream's timestamp before it checks the signature: one forged frame
    stamped far ahead made every genuine frame after it 'old' (a one-datagram DoS)."""
    link = MavlinkConnection(parse_link_url("udpin://0.0.0.0:14540"), 1, signing_key=KEY)
    ap = Px4Autopilot(link, 1, local_frame=frames.LocalFrame((0.0, 0.0, 0.0)))
    now = link.codec.signing.timestamp
    ap.ingest(_signed(KEY, now, _heartbeat()), AUTOPILOT)  # the link latches its autopilot
    seen = []
    for data in _forgery_then_genuine(now):
        ap.ingest(data, AUTOPILOT)
        seen.append(None if ap.state is None else ap.state.time_boot_ms)
    assert seen == [1000, 1000, 1020, 1020]
    assert link.counters.bad_signature == 2


def test_a_forged_signed_frame_does_not_block_the_bridges_link():
    link = Link("api", 1, None, lambda *_: None, Counters())
    signing.apply_key(link.mav, KEY, frozenset())
    got = [
        [m.time_boot_ms for m in link.decode(data)]
        for data in _forgery_then_genuine(link.mav.signing.timestamp)
    ]
    assert got == [[1000], [], [1020], []]
