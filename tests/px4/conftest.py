"""Tests against a real PX4 SITL build (``make test-px4``): the build comes from PX4_SITL_BUILD.

A missing or broken build is a failure, never a skip: these tests exist to say whether the
product flies a real PX4, and "not run" must not read as "passed".
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_bridge.px4sitl.instance import Px4Error, px4_binary

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def px4_build() -> Path:
    """``$PX4_SITL_BUILD`` (PX4's build/px4_sitl_default), checked; fails the test if unusable."""
    value = os.environ.get("PX4_SITL_BUILD")
    if not value:
        pytest.fail(
            "PX4_SITL_BUILD is not set: build PX4 SITL with ../shared/tools/build_px4.sh SRC "
            "REPOS and export PX4_SITL_BUILD=SRC/build/px4_sitl_default",
            pytrace=False,
        )
    try:
        px4_binary(Path(value))
    except Px4Error as exc:
        pytest.fail(f"PX4_SITL_BUILD: {exc}", pytrace=False)
    return Path(value)


def px4_processes() -> list[int]:
    """Live processes running a ``px4`` binary (an instance or its rcS clients)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            exe = os.readlink(entry / "exe")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if exe.endswith("/bin/px4") and state != "Z":
            found.append(int(entry.name))
    return found


class Flight:
    """``fleet sitl CONFIG --autopilot px4 --px4 BUILD --out OUT ARGS`` as a child process."""

    def __init__(self, config: Path, out: Path, build: Path, *args: str) -> None:
        argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config)]
        argv += ["--out", str(out), "--autopilot", "px4", "--px4", str(build), *args]
        self.out = out
        self.proc = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.stdout = self.stderr = ""

    def wait(self, timeout: float) -> int:
        try:
            self.stdout, self.stderr = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise
        return self.proc.returncode

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.stdout, self.stderr = self.proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.stdout, self.stderr = self.proc.communicate()


@pytest.fixture
def flights():
    """``start(config, out, build, *args)``; every flight is stopped afterwards."""
    started: list[Flight] = []

    def start(*args) -> Flight:
        f = Flight(*args)
        started.append(f)
        return f

    yield start
    for f in started:
        f.stop()
    deadline = time.monotonic() + 20
    while px4_processes() and time.monotonic() < deadline:
        time.sleep(0.5)
