"""``[mesh]``: defaults, keys and key files, and one clear line for every bad value."""

from __future__ import annotations

import os

import pytest

from companion.config import ConfigError, load_fleet_config, parse_fleet_config
from companion.mesh.settings import development_key, parse_mesh_section
from tests.conftest import PAPER, minimal_fleet


def _config(mesh: dict | None = None, source=None):
    data = minimal_fleet()
    if mesh is not None:
        data["mesh"] = mesh
    return parse_fleet_config(data, source=source)


def test_defaults_use_the_public_development_key() -> None:
    s = parse_mesh_section(_config())
    assert s.key_is_default and s.key_source == "default"
    assert s.key == development_key("mini")
    assert s.rate_hz == 100.0  # the controller's rate
    assert (s.timeout_s, s.stale_after_s, s.future_tolerance_s) == (0.5, 0.25, 0.1)
    assert s.multicast is None and s.delay_ms == 0.0
    assert "key=" not in repr(s)  # the key is never printed


def test_paper_config_parses() -> None:
    s = parse_mesh_section(load_fleet_config(PAPER))
    assert s.base_port == 15540


def test_hex_key_and_all_keys() -> None:
    s = parse_mesh_section(
        _config(
            {
                "host": "127.0.0.1",
                "base_port": 20000,
                "key": "00" * 16 + "ff" * 16,
                "timeout_s": 1.0,
                "stale_after_s": 0.5,
                "future_tolerance_s": 0.05,
                "replay_window": 128,
                "multicast": "239.255.1.2:15600",
                "rate_hz": 25.0,
                "delay_ms": 20.0,
                "jitter_ms": 5.0,
                "seed": 3,
                "hold_before_land_s": 2.0,
                "resume_after_s": 1.0,
            }
        )
    )
    assert s.key == bytes(16) + b"\xff" * 16 and not s.key_is_default
    assert s.base_port == 20000 and s.multicast == ("239.255.1.2", 15600)
    assert (s.rate_hz, s.delay_ms, s.jitter_ms, s.seed) == (25.0, 20.0, 5.0, 3)


def _key_file(tmp_path, content: bytes, mode: int = 0o600):
    path = tmp_path / "fleet.key"
    path.write_bytes(content)
    os.chmod(path, mode)
    return path


def test_key_file_hex_raw_and_relative_to_the_fleet_file(tmp_path) -> None:
    _key_file(tmp_path, b"ab" * 32 + b"\n")
    s = parse_mesh_section(_config({"key_file": "fleet.key"}, source=tmp_path / "fleet.toml"))
    assert s.key == b"\xab" * 32 and s.key_source == f"key_file {tmp_path / 'fleet.key'}"
    raw = bytes(range(200, 232))
    path = _key_file(tmp_path, raw, 0o640)  # group-readable is allowed
    assert parse_mesh_section(_config({"key_file": str(path)})).key == raw


BAD = [
    ({"key": "abc"}, "mesh.key: expected 32-128 hex digits"),
    ({"key": "zz" * 16}, "mesh.key: expected"),
    ({"key": "ab" * 16, "key_file": "x"}, "mesh.key_file: set key or key_file, not both"),
    ({"key_file": "/nonexistent/k"}, "mesh.key_file: cannot read /nonexistent/k"),
    ({"timeout_s": 0}, "mesh.timeout_s: must be > 0"),
    ({"timeout_s": 0.2}, "mesh.stale_after_s: must not exceed timeout_s (0.2 s), got 0.25"),
    ({"replay_window": 2}, "mesh.replay_window: must be >= 8"),
    ({"multicast": "10.0.0.1:15600"}, "mesh.multicast: 10.0.0.1 is not a multicast address"),
    ({"multicast": "239.1.1.1"}, "mesh.multicast: expected GROUP:PORT"),
    ({"multicast": "239.1.1.1:80"}, "mesh.multicast: port must be 1024-65535"),
    ({"delay_ms": 5, "jitter_ms": 6}, "mesh.jitter_ms: must not exceed delay_ms (5), got 6"),
    ({"rate_hz": "fast"}, "mesh.rate_hz: expected a number"),
    ({"keyy": "ab"}, "mesh.keyy: unknown key"),
]


@pytest.mark.parametrize(("mesh", "message"), BAD)
def test_bad_values_are_one_line(mesh, message) -> None:
    with pytest.raises(ConfigError) as info:
        parse_mesh_section(_config(mesh))
    text = str(info.value)
    assert text.startswith(message), text
    assert "\n" not in text


@pytest.mark.parametrize(
    ("content", "mode", "message"),
    [
        (b"ab" * 32, 0o644, "is accessible to every user (mode 0644); chmod o-rwx it"),
        (b"ab" * 32, 0o602, "is accessible to every user (mode 0602)"),
        (b"short", 0o600, "holds neither 32-128 hex digits nor 32 raw bytes"),
        (b"\xff" * 31, 0o600, "holds neither"),
    ],
)
def test_bad_key_files(tmp_path, content, mode, message) -> None:
    path = _key_file(tmp_path, content, mode)
    with pytest.raises(ConfigError, match=r"^mesh\.key_file: ") as info:
        parse_mesh_section(_config({"key_file": str(path)}))
    assert message in str(info.value)
