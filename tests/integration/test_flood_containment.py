"""100,000 hostile datagrams at a flying follower's ports change nothing that matters.

Issue 15's bar: a flood on each port while flying leaves containment within 2x of an undisturbed
run and no vehicle more than 0.5 m above its desired height. The three-vehicle fleet of
``test_fleet_sitl`` flies in lockstep (deterministic, so the undisturbed run is a fair
reference) once undisturbed and once per port, the follower's companion MAVLink port (forged and
junk MAVLink from another address) and its mesh port (junk and truncated packets), each flood
starting when the follower arms, and its operator-bus command topic on a real Mosquitto (junk,
malformed and stale commands: an unsigned bus obeys a well-formed fresh command by design, so a
flood that can still take the vehicle is not what this measures; signing is
``test_mqtt_command_flood``'s).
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

import paho.mqtt.client as paho
import pytest

from companion.bus import build_command
from tests.fixtures.mosquitto import Mosquitto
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


class MqttFlood(threading.Thread):
    """Publishes ``count`` hostile messages to F1's command topic (QoS 0, as fast as paho and
    the broker take them): junk bytes, broken JSON, unknown commands, commands an hour old."""

    def __init__(self, broker: Mosquitto, fleet: str, count: int) -> None:
        super().__init__(daemon=True)
        self.topic = f"quadfleet/{fleet}/F1/command"
        self.count, self.sent = count, 0
        self.halt = threading.Event()
        old = time.time() - 3600.0
        self.payloads = [
            os.urandom(64),
            b"{not json",
            b'{"command": "fly-away", "id": 1}',
            build_command("hold", topic=self.topic, id=7, sent_unix=old, lifetime_s=5.0),
            build_command("land", topic=self.topic, id=8, sent_unix=old, lifetime_s=5.0),
        ]
        self.client = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="flood")
        self.client.max_queued_messages_set(0)
        self.client.connect(broker.host, broker.port)
        self.client.loop_start()

    def run(self) -> None:
        n = len(self.payloads)
        while self.sent < self.count and not self.halt.is_set():
            for _ in range(500):
                self.client.publish(self.topic, self.payloads[self.sent % n], qos=0)
                self.sent += 1
            time.sleep(0.001)

    def stop(self) -> None:
        self.halt.set()
        self.join(60)
        self.client.loop_stop()
        self.client.disconnect()


def _mesh_junk() -> list[bytes]:
    junk = [os.urandom(n) for n in (1, 17, 64, 96, 128, 200, 512, 1400)]
    return [*junk, b"\x00" * 96, b"\xff" * 96, b"QF" + os.urandom(94)]


def _fly(tmp_path: Path, base: int, start, name: str, flood=None, *args: str):
    """One lockstep flight; ``flood()`` builds the flooder, started when F1 arms."""
    config = sitl_tests.three_vehicles(tmp_path / f"{name}.toml", base)
    out = tmp_path / name
    h = start(config, out, *args)
    flooder = None
    try:
        if flood is not None:
            assert _wait_for_text(out / "logs" / "F1.log", "-> arming", h.proc, 400), "no arming"
            flooder = flood()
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


def _bus_refusals(log: Path) -> dict[str, int]:
    """F1's operator-bus refusals by reason, from the line it logs at exit."""
    text = log.read_text()
    found = re.findall(r"operator bus at exit: received \d+, refused: (.*)", text)
    assert found, text[-2000:]
    return {k: int(v) for k, v in re.findall(r"([\w-]+) (\d+)", found[-1])}


def _phases(out: Path) -> str:
    """F1's phase changes, from its log."""
    log = (out / "logs" / "F1.log").read_text()
    return "\n".join(line for line in log.splitlines() if "phase " in line)


def _mesh_accepted(out: Path) -> tuple[int, int]:
    """(accepted, dropped) of F1's mesh, from the line it logs at exit."""
    text = (out / "logs" / "F1.log").read_text()
    found = re.findall(r"mesh at exit: .* accepted (\d+), dropped (\d+)", text)
    assert found, text[-2000:]
    return int(found[-1][0]), int(found[-1][1])


@pytest.mark.parametrize("port", ["mavlink", "mesh", "mqtt"])
def test_a_100k_flood_leaves_the_formation_as_it_was(
    tmp_path, port_block, harnesses, undisturbed, port
):
    base = port_block()
    with contextlib.ExitStack() as stack:
        args: tuple[str, ...] = ()
        if port == "mqtt":
            broker = stack.enter_context(Mosquitto(tmp_path / "broker"))
            args = ("--mqtt", broker.url())

            def flood():
                return MqttFlood(broker, "sitl3", FLOOD)
        else:
            target, frames = (
                (base + 2, forged_frames(FOLLOWER_SYSID))
                if port == "mavlink"
                else (base + 42, _mesh_junk())
            )

            def flood():
                return Flood(("127.0.0.1", target), frames, FLOOD)

        metrics, out, sent = _fly(tmp_path, base, harnesses, port, flood, *args)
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
    accepted, _ = _mesh_accepted(out)
    assert accepted >= quiet_accepted  # every genuine neighbour packet still got in
    if port == "mavlink":  # what reached the socket was shed by address, before parsing
        assert _link_summary(out / "logs" / "F1.log")["dropped"]["foreign_address"] >= 10_000
    elif port == "mesh":  # the socket filter shed the junk in the kernel
        text = (out / "logs" / "F1.log").read_text()
        kernel = re.findall(r"mesh at exit: .*kernel dropped (\d+)", text)
        assert kernel and int(kernel[-1]) >= 10_000, text[-2000:]
    else:  # the bus refused what reached it, each for its reason, and took no command
        refused = _bus_refusals(out / "logs" / "F1.log")
        assert sum(refused.values()) >= 1_000, refused
        phases = _phases(out)  # no stale command held or landed it before its time
        assert "-> holding" not in phases, phases
        assert "-> landing (mission complete)" in phases and phases.count("-> landing") == 1, phases
    log = (out / "logs" / "F1.log").read_text()
    assert "autopilot switched" not in log and "loop unhealthy" not in log
