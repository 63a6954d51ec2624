"""100,000 hostile datagrams at a flying follower's ports change nothing that matters.

Issue 15's bar: a flood on each port while flying leaves containment within 2x of an undisturbed
run and no vehicle more than 0.5 m above its desired height. The three-vehicle fleet of
``test_fleet_sitl`` flies in lockstep (deterministic, so the undisturbed run is a fair
reference) once undisturbed and once per port, the follower's companion MAVLink port (forged and
junk MAVLink from another address) and its mesh port (junk and truncated packets), each flood
starting when the follower arms. The operator-bus flood is ``test_mqtt_command_flood``'s.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import socket
import threading
import time
from pathlib import Path

import pytest

from tests.integration import test_fleet_sitl as sitl_tests
from tests.integration.test_link_hardening import (
    FOLLOWER_SYSID,
    _link_summary,
    _wait_for_text,
    forged_frames,
)

port_block = sitl_tests.port_block  # the fixtures that take ports and always stop the runs
harnesses = sitl_tests.harnesses

FLOOD = 100_000
"""Datagrams per flood."""


class Flood(threading.Thread):
    """Sends ``count`` datagrams from ``frames`` (round robin) to ``target`` as fast as the host
    lets it, in bursts, from its own port."""

    def __init__(self, target: tuple[str, int], frames: list[bytes], count: int) -> None:
        super().__init__(daemon=True)
        self.target, self.frames, self.count = target, frames, count
        self.sent = 0
        self.halt = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def run(self) -> None:
        n = len(self.frames)
        while self.sent < self.count and not self.halt.is_set():
            for _ in range(500):
                with contextlib.suppress(OSError):  # a full buffer: the kernel sheds it
                    self.sock.sendto(self.frames[self.sent % n], self.target)
                self.sent += 1
            time.sleep(0.001)

    def stop(self) -> None:
        self.halt.set()
        self.join(30)
        self.sock.close()


def _mesh_junk() -> list[bytes]:
    junk = [os.urandom(n) for n in (1, 17, 64, 96, 128, 200, 512, 1400)]
    return [*junk, b"\x00" * 96, b"\xff" * 96, b"QF" + os.urandom(94)]


def _fly(tmp_path: Path, base: int, start, name: str, flood: tuple[int, list[bytes]] | None):
    config = sitl_tests.three_vehicles(tmp_path / f"{name}.toml", base)
    out = tmp_path / name
    h = start(config, out)
    flooder = None
    try:
        if flood is not None:
            assert _wait_for_text(out / "logs" / "F1.log", "-> arming", h.proc, 400), "no arming"
            flooder = Flood(("127.0.0.1", flood[0]), flood[1], FLOOD)
            flooder.start()
        h.wait(600)
    finally:
        if flooder is not None:
            flooder.stop()
    assert h.proc.returncode == 0, h.stderr[-3000:]
    assert "Traceback" not in h.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics, out, (flooder.sent if flooder else 0)


def _worst_climb(out: Path) -> float:
    """Largest height above the desired one, over the mission's samples."""
    worst = 0.0
    with (out / "states.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            if float(row["t"]) >= 0.5 and row["z_des"] not in ("", "nan"):
                worst = max(worst, float(row["z"]) - float(row["z_des"]))
    return worst


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory, port_block, harnesses):
    tmp = tmp_path_factory.mktemp("undisturbed")
    metrics, out, _ = _fly(tmp, port_block(), harnesses, "quiet", None)
    return metrics, _worst_climb(out), _mesh_accepted(out)


def _mesh_accepted(out: Path) -> tuple[int, int]:
    """(accepted, dropped) of F1's mesh, from the line it logs at exit."""
    text = (out / "logs" / "F1.log").read_text()
    found = re.findall(r"mesh at exit: .* accepted (\d+), dropped (\d+)", text)
    assert found, text[-2000:]
    return int(found[-1][0]), int(found[-1][1])


@pytest.mark.parametrize("port", ["mavlink", "mesh"])
def test_a_100k_flood_leaves_the_formation_as_it_was(
    tmp_path, port_block, harnesses, undisturbed, port
):
    base = port_block()
    target, frames = (
        (base + 2, forged_frames(FOLLOWER_SYSID))
        if port == "mavlink"
        else (base + 42, _mesh_junk())
    )
    metrics, out, sent = _fly(tmp_path, base, harnesses, port, (target, frames))
    quiet, quiet_climb, (quiet_accepted, _) = undisturbed
    climb = _worst_climb(out)
    print(
        f"{port}: {sent} datagrams; containment {metrics['containment_error_rms_m']:.4f} m "
        f"(undisturbed {quiet['containment_error_rms_m']:.4f}), worst climb {climb:.3f} m "
        f"(undisturbed {quiet_climb:.3f}), min separation {metrics['min_separation_m']:.3f} m"
    )
    assert sent >= FLOOD  # the whole flood went out while the fleet flew
    assert metrics["failures"] == [], metrics["failures"]
    assert metrics["containment_error_rms_m"] <= 2.0 * quiet["containment_error_rms_m"] + 1e-4
    assert climb <= 0.5
    assert metrics["min_separation_m"] >= sitl_tests.SAFETY_M
    accepted, dropped = _mesh_accepted(out)
    assert accepted >= quiet_accepted  # every genuine neighbour packet still got in
    if port == "mavlink":  # what reached the socket was shed by address, before parsing
        assert _link_summary(out / "logs" / "F1.log")["dropped"]["foreign_address"] >= 10_000
    else:  # what the kernel's buffer let through was dropped unverified (964-1,683 seen)
        assert dropped >= 100
    log = (out / "logs" / "F1.log").read_text()
    assert "autopilot switched" not in log and "loop unhealthy" not in log
