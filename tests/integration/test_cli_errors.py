"""Every bad argument and every occupied port: one line on stderr and the documented exit code.

Real processes (``companion``, ``sitl-bridge``, ``fleet``) on real sockets; the ports a test
occupies are bound by the test itself (free ones, picked by the OS). Exit codes are the tables
in docs/companion.md, docs/sitl-bridge.md and the README's command list.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys

import pytest

from tests.conftest import REPO
from tests.integration.test_bridge_support import free_ports, write_fleet

TIMEOUT_S = 120.0  # a refusal comes before any flight; the bound only catches a hang


def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )


def _one_line(proc: subprocess.CompletedProcess, code: int, *words: str) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 1, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@contextlib.contextmanager
def _occupied(port: int, host: str = "0.0.0.0"):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, port))
        yield


@pytest.fixture
def fleet(tmp_path):
    """Two leaders; every port (MAVLink, bridge, mesh) free and known to the test."""
    f = write_fleet(tmp_path, n=2)
    mesh = free_ports(2)
    text = f.path.read_text()
    for k, port in enumerate(f.companion_ports):
        line = f'mavlink = "udpin:0.0.0.0:{port}"'
        text = text.replace(line, f'{line}\nmesh = "127.0.0.1:{mesh[k]}"')
    f.path.write_text(text)
    return f, mesh


# -- companion ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--log", "/proc/nope"], ["--log /proc/nope", "cannot create"]),
        (["--log", "/dev/null"], ["--log /dev/null", "not a directory"]),
        (["--mavlink", ""], ["--mavlink", "empty URL"]),
        (["--mavlink", "udpin:0.0.0.0:99999"], ["bad MAVLink URL"]),
        (["--vehicle", "NOPE"], ["NOPE"]),
    ],
)
def test_companion_refuses_bad_arguments_with_exit_2(fleet, extra, words):
    f, _ = fleet
    args = ["--config", str(f.path), "--vehicle", "L1", *extra]
    _one_line(_run("companion.cli", *args), 2, "companion: error:", *words)


def test_companion_exits_3_when_its_mavlink_port_is_taken(fleet):
    f, _ = fleet
    with _occupied(f.companion_ports[0]):
        proc = _run("companion.cli", "--config", str(f.path), "--vehicle", "L1")
    _one_line(proc, 3, f"{f.companion_ports[0]}", "in use")


def test_companion_exits_3_when_its_mesh_port_is_taken(fleet):
    f, mesh = fleet
    with _occupied(mesh[0], "127.0.0.1"):
        proc = _run("companion.cli", "--config", str(f.path), "--vehicle", "L1")
    _one_line(proc, 3, f"mesh: cannot bind 127.0.0.1:{mesh[0]} for L1", "in use")


# -- sitl-bridge --------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0", "soon"])
def test_bridge_refuses_a_bad_duration_with_exit_2(fleet, value):
    f, _ = fleet
    proc = _run("sitl_bridge.cli", "--config", str(f.path), "--duration", value)
    _one_line(proc, 2, "sitl-bridge:", "--duration")


def test_bridge_exits_1_for_an_unwritable_out(fleet):
    f, _ = fleet
    proc = _run("sitl_bridge.cli", "--config", str(f.path), "--out", "/dev/null")
    _one_line(proc, 1, "sitl-bridge:", "/dev/null")


@pytest.mark.parametrize("which", ["api", "gcs"])
def test_bridge_exits_1_when_a_port_is_taken(fleet, which):
    f, _ = fleet
    gcs_port = free_ports(1)[0]
    text = f.path.read_text().replace("[sitl]\n", f"[sitl]\ngcs_bind_base_port = {gcs_port}\n")
    f.path.write_text(text)
    port, host = (f.bridge_ports[1], "127.0.0.1") if which == "api" else (gcs_port, "0.0.0.0")
    with _occupied(port, host):
        proc = _run("sitl_bridge.cli", "--config", str(f.path), "--gcs", "--duration", "1")
    _one_line(proc, 1, "sitl-bridge:", f"{port}", "in use")


# -- fleet --------------------------------------------------------------------------------

_NEW = ["new", "--leaders", "2", "--followers", "1"]
_TUNE = ["tune", "configs/paper.toml", "--out", "OUT", "--law", "pid"]


@pytest.mark.parametrize(
    "args",
    [
        [*_NEW, "--safety-distance", "nan"],
        [*_NEW, "--safety-distance", "-0.3"],
        [*_NEW, "--duration", "inf"],
        [*_NEW, "--duration", "0"],
        [*_NEW, "--duration", "0.5"],  # below the 1 s a generated mission's segments need
        ["new", "--leaders", "0", "--followers", "1"],
        ["new", "--leaders", "2", "--followers", "-1"],
        ["new", "--leaders", "2.5", "--followers", "1"],
        ["sim", "configs/paper.toml", "--out", "OUT", "--duration", "nan"],
        ["compare", "configs/paper.toml", "--out", "OUT", "--duration", "-1"],
        ["sweep", "configs/paper.toml", "--out", "OUT", "--runs", "0"],
        ["sweep", "configs/paper.toml", "--out", "OUT", "--runs", "2", "--duration", "inf"],
        ["sweep", "configs/paper.toml", "--out", "OUT", "--runs", "2", "--workers", "0"],
        [*_TUNE, "--trials", "0"],
        [*_TUNE, "--trials", "2", "--draws", "-1"],
        [*_TUNE, "--trials", "2", "--duration", "inf"],
        [*_TUNE, "--trials", "2", "--mission-duration", "0"],
        [*_TUNE, "--trials", "2", "--max-saturation", "nan"],
        [*_TUNE, "--trials", "2", "--workers", "0"],
        ["sitl", "configs/paper.toml", "--out", "OUT", "--timeout", "nan"],
        ["sitl", "configs/paper.toml", "--out", "OUT", "--kill", "L1@inf"],
        ["sitl", "configs/paper.toml", "--out", "OUT", "--netns", "--loss", "nan"],
    ],
)
def test_fleet_refuses_nonfinite_and_negative_numbers_with_exit_2(tmp_path, args):
    out = tmp_path / "out"
    args = [str(out) if a == "OUT" else a for a in args]
    proc = _run("sitl_bridge.fleet.cli", *args)
    _one_line(proc, 2, "fleet")
    assert proc.stdout == "" and not out.exists()  # nothing written, no NaN fleet file


def test_fleet_sitl_exits_3_when_a_fleet_port_is_taken(fleet, tmp_path):
    f, _ = fleet
    out = tmp_path / "run"
    with _occupied(f.bridge_ports[0], "127.0.0.1"):
        proc = _run("sitl_bridge.fleet.cli", "sitl", str(f.path), "--out", str(out))
    _one_line(proc, 3, "ports already in use", f"127.0.0.1:{f.bridge_ports[0]}")
    assert not out.exists()
