"""Fuzz the fleet-file loader as ``fleet check`` runs it: bytes -> UTF-8 -> tomllib ->
``parse_fleet_config`` -> every subsystem's section parser, the graph and the mission.

The harness runs in a folder of its own holding the kinds of file a fleet file may name for a
key or password (hex, raw, world-readable, binary, oversize, a directory, a FIFO, a link to
/dev/zero); the dictionary names them, so the fuzzer reaches the file readers too.
A bug is any exception other than :class:`ConfigError` (and the decode errors of a file that
is not UTF-8 TOML, which ``load_fleet_config`` turns into ConfigError), or a ConfigError whose
message is not one line.
"""

from __future__ import annotations

import importlib
import os
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path

import atheris

from tests.fuzz import runner

LAZY = (
    "companion.bus",
    "companion.control.safety",
    "companion.mesh.settings",
    "companion.recorder",
    "companion.settings",
    "sitl_bridge.fleet.sweep.config",
)

with atheris.instrument_imports(include=runner.INSTRUMENTED):
    from companion.config import ConfigError, parse_fleet_config
    from sitl_bridge.fleet.check import check_config

    # check_config imports the subsystems' parsers lazily; import them here to instrument them.
    for _name in LAZY:
        importlib.import_module(_name)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SANDBOX_FILES = {
    "key.hex": (b"a1" * 32, 0o600),
    "key.raw": (bytes(range(32)), 0o600),
    "key.open": (b"b2" * 32, 0o644),
    "key.bin": (bytes(range(128, 192)), 0o600),
    "key.big": (b"c3" * 40_000, 0o600),
    "pass.txt": (b"secret\n", 0o600),
}


SANDBOX_PREFIX = "quadfleet-fuzz-fleet-"


def _sandbox() -> Path:
    """A private folder with every kind of file a fleet file could name; the cwd from now.

    libFuzzer ends the process without Python's atexit, so each run removes the folders of
    earlier runs whose process is gone (the folder's name ends with its pid)."""
    tmp = Path(tempfile.gettempdir())
    for old in tmp.glob(f"{SANDBOX_PREFIX}*"):
        pid = old.name.removeprefix(SANDBOX_PREFIX)
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            shutil.rmtree(old, ignore_errors=True)
    folder = tmp / f"{SANDBOX_PREFIX}{os.getpid()}"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(mode=0o700)
    for name, (data, mode) in SANDBOX_FILES.items():
        (folder / name).write_bytes(data)
        (folder / name).chmod(mode)
    (folder / "dir").mkdir()
    os.mkfifo(folder / "fifo", 0o600)
    (folder / "zero").symlink_to("/dev/zero")
    os.chdir(folder)
    return folder


def one_input(data: bytes) -> None:
    try:
        text = data.decode("utf-8")
        table = tomllib.loads(text)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return
    try:
        check_config(parse_fleet_config(table))
    except ConfigError as exc:
        message = str(exc)
        assert message and "\n" not in message, f"ConfigError not one line: {message!r}"


MINIMAL = b"""[fleet]
name = "fuzz"
safety_distance_m = 0.2

[controller]
rate_hz = 50.0

[mission]
duration_s = 10.0
segments = [{ kind = "takeoff", start_s = 0.0, altitude_m = 1.5, duration_s = 3.0 }]
formations = [{ name = "ring", start_s = 0.0, shape = "polygon", radius_m = 1.0 }]

[[vehicles]]
id = "L1"
role = "leader"
initial = [0.0, 0.0, 0.0, 0.0]

[[vehicles]]
id = "L2"
role = "leader"
initial = [2.0, 0.0, 0.0, 0.0]

[[vehicles]]
id = "F1"
role = "follower"
neighbours = ["L1", "L2"]
initial = [1.0, -2.0, 0.0, 0.0]
"""


def seeds() -> dict[str, bytes]:
    """The real fleet files of configs/, and a minimal one (short inputs mutate faster)."""
    out = {p.parent.name + "-" + p.stem: p.read_bytes() for p in sorted(CONFIGS.rglob("*.toml"))}
    out["minimal"] = MINIMAL
    return out


if __name__ == "__main__":
    _sandbox()
    runner.main(one_input)
    sys.exit(0)
