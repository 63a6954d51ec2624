"""configs/field/: the example fleets for real drones validate with `fleet check`."""

import secrets
import shutil

import pytest

from companion.bus import CommandAuth, parse_mqtt_section
from companion.config import load_fleet_config
from companion.settings import LocalFrameRule, StartRule, parse_link_section
from tests.conftest import REPO, run_fleet

FIELD = sorted((REPO / "configs" / "field").glob("*.toml"))


def _install(tmp_path, source):
    """Copy a field config next to freshly made secrets, as deploy/INSTALL.md does."""
    target = tmp_path / source.name
    shutil.copy(source, target)
    keys = tmp_path / "keys"
    keys.mkdir()
    for name in ("mesh.key", "mavlink.key", "command.key"):
        (keys / name).write_text(secrets.token_hex(32))
    (keys / "mqtt.password").write_text("not-a-real-password\n")
    (keys / "ground-ca.pem").write_text("")
    for f in keys.iterdir():
        f.chmod(0o600)
    return target


def _check(path):
    return run_fleet("check", path, timeout=120)


@pytest.mark.parametrize("source", FIELD, ids=[p.name for p in FIELD])
def test_field_config_passes_fleet_check(tmp_path, source):
    proc = _check(_install(tmp_path, source))
    assert proc.returncode == 0, proc.stderr
    assert "containment weights" in proc.stdout


def test_field_config_is_set_up_for_real_drones(tmp_path):
    config = load_fleet_config(_install(tmp_path, REPO / "configs" / "field" / "fleet.toml"))
    link = parse_link_section(config)
    assert link.start is StartRule.COMMAND and link.local_frame is LocalFrameRule.GPS_ORIGIN
    assert link.signing_key is not None and len(link.signing_key) == 32
    assert {v.mavlink_url.split(":")[0] for v in config.vehicles} <= {"serial", "udpin"}
    assert all(not v.mesh_address[0].startswith("127.") for v in config.vehicles)
    mqtt = parse_mqtt_section(config)
    assert mqtt.command_auth is CommandAuth.HMAC and len(mqtt.command_key) == 32
    assert mqtt.require_stamp and mqtt.user_name("field", "F1") == "F1"


def test_field_config_refuses_a_world_readable_key(tmp_path):
    path = _install(tmp_path, REPO / "configs" / "field" / "fleet.toml")
    (tmp_path / "keys" / "mesh.key").chmod(0o644)
    proc = _check(path)
    assert proc.returncode == 2 and "mesh.key_file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_field_config_without_its_keys_fails_in_one_line():
    proc = _check(REPO / "configs" / "field" / "fleet.toml")  # the repo ships no secrets
    assert proc.returncode == 2 and "keys/" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
