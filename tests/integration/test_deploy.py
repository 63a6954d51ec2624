"""The companion's systemd unit: it parses cleanly and stays hardened."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

UNIT = REPO / "deploy" / "companion@.service"
ANALYZE = shutil.which("systemd-analyze")


def _installable(tmp_path: Path, text: str, name: str = "companion@.service") -> Path:
    """The unit with its /opt paths pointed at this checkout's venv, as an install would."""
    bin_dir = Path(sys.executable).parent
    unit = tmp_path / name
    unit.write_text(text.replace("/opt/quadfleet/venv/bin", str(bin_dir)))
    return unit


def _verify(unit: Path, instance: str) -> subprocess.CompletedProcess:
    assert ANALYZE is not None, "systemd-analyze missing: .ci/run installs systemd"
    return subprocess.run(
        [ANALYZE, "verify", "--man=no", f"{unit.parent}/{instance}"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=unit.parent,
    )


def test_unit_verifies_without_warnings(tmp_path):
    _installable(tmp_path, UNIT.read_text())
    proc = _verify(tmp_path / "companion@.service", "companion@F1.service")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "", proc.stderr


def test_verify_catches_a_broken_unit(tmp_path):
    """The check above can fail: a typo in a directive is reported."""
    broken = UNIT.read_text().replace("Restart=on-failure", "Restart=sometimes")
    _installable(tmp_path, broken)
    proc = _verify(tmp_path / "companion@.service", "companion@F1.service")
    assert "Failed to parse" in proc.stderr


def test_unit_is_hardened_and_checks_the_fleet_file_first(tmp_path):
    text = UNIT.read_text()
    assert re.search(r"^ExecStartPre=.*fleet check \$\{QUADFLEET_CONFIG\}", text, re.M)
    assert "RestartPreventExitStatus=2 4" in text  # never restart a refused takeover
    assert "--vehicle %i" in text
    unit = _installable(tmp_path, text)
    proc = subprocess.run(
        [ANALYZE, "security", "--offline=yes", str(unit.parent / "companion@F1.service")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d)", proc.stdout + proc.stderr)
    assert match, proc.stdout + proc.stderr
    assert float(match.group(1)) <= 3.0  # systemd's "OK" band; an unhardened unit scores 9.6


def test_env_file_names_what_the_unit_uses():
    env = (REPO / "deploy" / "companion.env").read_text()
    for name in ("QUADFLEET_CONFIG", "QUADFLEET_LOG_DIR", "QUADFLEET_ARGS"):
        assert re.search(rf"^{name}=", env, re.M)
        assert name in UNIT.read_text()
