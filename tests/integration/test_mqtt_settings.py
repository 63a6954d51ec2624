"""``[mqtt]`` parsing and the operator bus's message formats (no broker needed)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from companion.bus import (
    MAX_COMMAND_BYTES,
    CommandError,
    CommandKind,
    TelemetryError,
    parse_command,
    parse_mqtt_section,
    telemetry_body,
)
from companion.bus.messages import ack_payload, dumps
from companion.config import ConfigError, parse_fleet_config
from tests.conftest import minimal_fleet


def _config(mqtt: dict | None, source=None):
    data = minimal_fleet()
    if mqtt is not None:
        data["mqtt"] = mqtt
    return parse_fleet_config(data, source=source)


def test_absent_or_disabled_means_no_bus() -> None:
    assert parse_mqtt_section(_config(None)) is None
    assert parse_mqtt_section(_config({"enabled": False, "url": "junk"})) is None


def test_defaults_and_urls() -> None:
    s = parse_mqtt_section(_config({"url": "mqtt://broker.local"}))
    assert (s.host, s.port, s.tls) == ("broker.local", 1883, False)
    assert (s.telemetry_hz, s.qos, s.keepalive_s) == (5.0, 0, 10)
    assert s.client_identifier("mini", "F1") == "quadfleet-mini-F1"
    s = parse_mqtt_section(_config({"url": "mqtts://10.0.0.2"}))
    assert (s.port, s.tls) == (8883, True)
    assert parse_mqtt_section(_config({"url": "mqtt://h:1999/"})).port == 1999


def _secret(tmp_path, name: str, text: str, mode: int = 0o600):
    path = tmp_path / name
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_credentials_and_tls_files_relative_to_the_fleet_file(tmp_path) -> None:
    _secret(tmp_path, "pw", "hunter2\nignored\n")
    for name in ("ca.crt", "client.crt"):
        _secret(tmp_path, name, "PEM", 0o644)
    _secret(tmp_path, "client.key", "KEY")
    s = parse_mqtt_section(
        _config(
            {
                "url": "mqtts://broker:8884",
                "username": "drone",
                "password_file": "pw",
                "ca_file": "ca.crt",
                "cert_file": "client.crt",
                "key_file": "client.key",
                "telemetry_hz": 2,
                "qos": 1,
                "keepalive_s": 30,
                "client_id": "qf-{vehicle}",
                "reconnect_min_s": 0.1,
                "reconnect_max_s": 5,
            },
            source=tmp_path / "fleet.toml",
        )
    )
    assert s.password == "hunter2" and "hunter2" not in repr(s)
    assert s.ca_file == tmp_path / "ca.crt" and s.key_file == tmp_path / "client.key"
    assert s.client_identifier("mini", "L2") == "qf-L2"


BAD = [
    ({}, "mqtt.url: missing (required)"),
    ({"url": "http://x"}, "mqtt.url: expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT]"),
    ({"url": "mqtt://"}, "mqtt.url: expected mqtt://HOST"),
    ({"url": "mqtt://h:99999"}, "mqtt.url: expected mqtt://HOST"),
    ({"url": "mqtt://u:p@h"}, "mqtt.url: put credentials in username / password_file"),
    ({"url": "mqtt://h/topic"}, "mqtt.url: expected no path or query"),
    ({"url": "mqtt://h", "password": "x"}, "mqtt.password: a password needs a username"),
    (
        {"url": "mqtt://h", "username": "u", "password": "x", "password_file": "y"},
        "mqtt.password_file: set password or password_file, not both",
    ),
    ({"url": "mqtt://h", "password_file": "/nope"}, "mqtt.password_file: cannot read /nope"),
    ({"url": "mqtt://h", "qos": 3}, "mqtt.qos: must be <= 2"),
    ({"url": "mqtt://h", "telemetry_hz": 0}, "mqtt.telemetry_hz: must be > 0"),
    ({"url": "mqtt://h", "client_id": "x-{id}"}, "mqtt.client_id: unknown placeholder {id}"),
    ({"url": "mqtt://h", "client_id": "fixed"}, "mqtt.client_id: must contain {vehicle}"),
    (
        {"url": "mqtt://h", "reconnect_min_s": 5, "reconnect_max_s": 1},
        "mqtt.reconnect_max_s: must be >= reconnect_min_s (5), got 1",
    ),
    ({"url": "mqtt://h", "tls": True}, "mqtt.tls: unknown key"),
    ({"url": "mqtt://h", "command_auth": "rsa"}, "mqtt.command_auth: must be one of 'none'"),
    (
        {"url": "mqtt://h", "command_auth": "hmac"},
        'mqtt.command_auth: command_auth = "hmac" needs command_key',
    ),
    (
        {"url": "mqtt://h", "command_auth": "hmac", "command_key": "ab" * 16, "require_stamp": 0},
        "mqtt.require_stamp: expected true or false",
    ),
    (
        {
            "url": "mqtt://h",
            "command_auth": "hmac",
            "command_key": "ab" * 16,
            "require_stamp": False,
        },
        "mqtt.require_stamp: signed commands must be stamped",
    ),
    ({"url": "mqtt://h", "command_key": "abc"}, "mqtt.command_key: expected 32-128 hex digits"),
    ({"url": "mqtt://h", "command_lifetime_s": 0}, "mqtt.command_lifetime_s: must be > 0"),
    ({"url": "mqtt://h", "command_lifetime_s": 301}, "mqtt.command_lifetime_s: must be <= 300"),
    ({"url": "mqtt://h", "clock_tolerance_s": -1}, "mqtt.clock_tolerance_s: must be >= 0"),
]


def test_command_rules_default_to_stamped_unsigned_commands() -> None:
    s = parse_mqtt_section(_config({"url": "mqtt://h"}))
    assert s.require_stamp and s.command_auth == "none" and s.command_key is None
    assert (s.command_lifetime_s, s.clock_tolerance_s) == (5.0, 1.0)


def test_command_key_from_the_table_a_file_or_the_mesh(tmp_path) -> None:
    s = parse_mqtt_section(
        _config({"url": "mqtt://h", "command_auth": "hmac", "command_key": "0f" * 20})
    )
    assert s.command_key == bytes([15]) * 20 and "0f0f" not in repr(s)
    _secret(tmp_path, "k.hex", "ab" * 32 + "\n")
    s = parse_mqtt_section(
        _config(
            {"url": "mqtt://h", "command_auth": "hmac", "command_key_file": "k.hex"},
            source=tmp_path / "fleet.toml",
        )
    )
    assert s.command_key == bytes([0xAB]) * 32
    loose = _secret(tmp_path, "loose.hex", "ab" * 32, 0o644)
    with pytest.raises(ConfigError, match=r"^mqtt\.command_key_file: .* accessible to every"):
        parse_mqtt_section(
            _config({"url": "mqtt://h", "command_auth": "hmac", "command_key_file": str(loose)})
        )
    data = minimal_fleet()
    data["mesh"] = {"key": "cd" * 32}
    data["mqtt"] = {"url": "mqtt://h", "command_auth": "hmac"}
    assert parse_mqtt_section(parse_fleet_config(data)).command_key == bytes([0xCD]) * 32
    data["mesh"] = {}  # the public development key is no key for commands
    with pytest.raises(ConfigError, match="needs command_key"):
        parse_mqtt_section(parse_fleet_config(data))
    data["mqtt"] = {"url": "mqtt://h", "command_key": "ab" * 16}  # auth off: no key kept
    assert parse_mqtt_section(parse_fleet_config(data)).command_key is None


@pytest.mark.parametrize(("mqtt", "message"), BAD)
def test_bad_values_are_one_line(mqtt, message) -> None:
    with pytest.raises(ConfigError) as info:
        parse_mqtt_section(_config(mqtt))
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


def test_tls_files_need_mqtts_and_keys_must_be_private(tmp_path) -> None:
    ca = _secret(tmp_path, "ca.crt", "PEM", 0o644)
    with pytest.raises(ConfigError, match=r"^mqtt\.ca_file: TLS files need an mqtts:// url"):
        parse_mqtt_section(_config({"url": "mqtt://h", "ca_file": str(ca)}))
    cert = _secret(tmp_path, "c.crt", "PEM", 0o644)
    key = _secret(tmp_path, "c.key", "KEY", 0o644)
    with pytest.raises(ConfigError, match=r"^mqtt\.key_file: .* is accessible to every user"):
        parse_mqtt_section(
            _config({"url": "mqtts://h", "cert_file": str(cert), "key_file": str(key)})
        )
    with pytest.raises(ConfigError, match=r"^mqtt\.key_file: a client key needs cert_file"):
        os.chmod(key, 0o600)
        parse_mqtt_section(_config({"url": "mqtts://h", "key_file": str(key)}))


# -- commands --------------------------------------------------------------------------------

FORMATIONS = ("line", "wide")


def _parse(payload: bytes, fleet_wide: bool = False):
    return parse_command(payload, formations=FORMATIONS, fleet_wide=fleet_wide, received_unix=1.0)


def test_good_commands() -> None:
    c = _parse(b'{"command": "land", "id": "r1"}')
    assert (c.kind, c.id, c.formation, c.fleet_wide) == (CommandKind.LAND, "r1", None, False)
    c = _parse(b'{"command": "formation", "formation": "wide", "id": 7}', fleet_wide=True)
    assert (c.kind, c.id, c.formation, c.fleet_wide) == (CommandKind.FORMATION, 7, "wide", True)
    assert _parse(b'{"command":"start"}').id is None
    assert _parse(b'{"command":"hold"}').kind is CommandKind.HOLD


BAD_COMMANDS = [
    (b"", "not JSON"),
    (b"land", "not JSON"),
    (b"\xff\xfe{}", "not UTF-8 text"),
    (b"[1, 2]", "expected a JSON object, got an array"),
    (b'"land"', "expected a JSON object, got a string"),
    (b"{}", "command: missing"),
    (b'{"command": 5}', "command: expected a string, got a number"),
    (b'{"command": null}', "command: expected a string, got null"),
    (b'{"command": "fly"}', "command: unknown 'fly' (start, hold, land, formation)"),
    (b'{"command": "land", "speed": 3}', "unknown key 'speed' for land"),
    (b'{"command": "land", "formation": "wide"}', "unknown key 'formation' for land"),
    (b'{"command": "formation"}', "formation: expected a formation name, got null"),
    (b'{"command": "formation", "formation": "circle"}', "formation: unknown 'circle' (line, "),
    (b'{"command": "land", "id": true}', "id: expected a string of 1-64 characters"),
    (b'{"command": "land", "id": ""}', "id: expected a string"),
    (b'{"command": "land", "id": [1]}', "id: expected a string"),
    (b'{"command": "land", "command": "start"}', "not JSON: duplicate key 'command'"),
    (b'{"command": NaN}', "not JSON: NaN is not JSON"),
    (b"[" * 2000 + b"]" * 2000, "not JSON: nested too deeply"),
    (b'{"command": "land", "pad": "' + b"x" * MAX_COMMAND_BYTES + b'"}', "oversize: "),
]


@pytest.mark.parametrize(("payload", "message"), BAD_COMMANDS)
def test_bad_commands_say_why_in_one_line(payload, message) -> None:
    with pytest.raises(CommandError) as info:
        _parse(payload)
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


def test_error_acks_echo_what_could_be_read() -> None:
    with pytest.raises(CommandError) as info:
        _parse(b'{"command": "formation", "formation": "circle", "id": "q9"}')
    ack = json.loads(ack_payload("F1", info.value.id, info.value.command, False, str(info.value)))
    assert ack == {
        "vehicle": "F1",
        "id": "q9",
        "command": "formation",
        "ok": False,
        "error": "formation: unknown 'circle' (line, wide)",
    }


# -- telemetry -------------------------------------------------------------------------------


def _strict(payload: bytes):
    def no_constant(name):
        raise AssertionError(f"{name} in JSON")

    return json.loads(payload, parse_constant=no_constant)


def test_telemetry_is_strict_json_with_nan_as_null() -> None:
    body = telemetry_body(
        {
            "t": np.float64(1.5),
            "mode": "formation",
            "position": np.array([1.0, math.nan, 3.0]),
            "sigma": [0.1, math.inf, -math.inf, 0.0],
            "gains": (np.float32(0.5), 1, 2, 3),
            "errors": ["mesh: lost L2\nsecond line"],
            "mesh": {"lost": ["L2"], "ages": {"L1": 0.01, "L2": math.inf}, "ok": np.bool_(True)},
            "loop": {"misses": np.int64(3), "p99_ms": np.float64(1.2)},
        }
    )
    out = _strict(dumps(body))
    assert out["position"] == [1.0, None, 3.0]
    assert out["sigma"] == [0.1, None, None, 0.0]
    assert out["errors"] == ["mesh: lost L2 second line"]
    assert out["mesh"] == {"lost": ["L2"], "ages": {"L1": 0.01, "L2": None}, "ok": True}
    assert out["loop"] == {"misses": 3, "p99_ms": 1.2}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"mode": "x"}, "telemetry.t: missing"),
        ({"t": 0, "mode": "x", "speed": 1}, "telemetry.speed: unknown key"),
        ({"t": "now", "mode": "x"}, "telemetry.t: expected a number"),
        ({"t": 0, "mode": 3}, "telemetry.mode: expected a string"),
        ({"t": 0, "mode": "x", "position": [1, 2]}, "telemetry.position: expected 3 numbers"),
        ({"t": 0, "mode": "x", "gains": [1, 2, "a", 4]}, "telemetry.gains[2]: expected a number"),
        ({"t": 0, "mode": "x", "mesh": {1: 2}}, "telemetry.mesh: keys must be strings"),
        ({"t": 0, "mode": "x", "link": {"s": object()}}, "telemetry.link.s: object is not JSON"),
        ({"t": 0, "mode": "x", "extra": {"a": {"b": {"c": {"d": 1}}}}}, "telemetry.extra.a.b.c"),
    ],
)
def test_bad_telemetry_is_refused_with_the_key(data, message) -> None:
    with pytest.raises(TelemetryError, match="^" + message.replace("[", r"\[").replace("]", r"\]")):
        telemetry_body(data)
