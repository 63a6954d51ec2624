"""deploy/mosquitto.acl and the password file example, on a real Mosquitto started here.

The ACL is used as shipped (fleet "field"): drones log in as their vehicle id, the operators
as "operator". MQTT 3.1.1 gives a publisher no error when the ACL refuses its message, so
every refusal is shown by what a subscriber allowed to read everything did (not) receive,
with a permitted message sent afterwards on the same connection as the sentinel.
"""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

from companion.bus import OperatorBus, parse_mqtt_section
from companion.config import load_fleet_config
from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet
from tests.fixtures.mosquitto import Mosquitto

pytestmark = pytest.mark.timeout(180)

ACL = REPO / "deploy" / "mosquitto.acl"
PASSWD_EXAMPLE = REPO / "deploy" / "mosquitto.passwd.example"
USERS = {"operator": "op-secret", "F1": "f1-secret", "L1": "l1-secret"}


class Client:
    """A paho client logged in as ``user``, recording what it receives."""

    def __init__(self, broker: Mosquitto, user: str, password: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()
        self.connected = threading.Event()
        self.refused: str | None = None
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"t-{user}-{time.time_ns()}")
        c.username_pw_set(user, password)
        c.on_connect = self._on_connect
        c.on_message = self._on_message
        c.connect(broker.host, broker.port, keepalive=10)
        c.loop_start()
        self.c = c

    def _on_connect(self, _c, _u, _f, reason, _p) -> None:
        if reason.is_failure:
            self.refused = str(reason)
        self.connected.set()

    def _on_message(self, _c, _u, msg) -> None:
        with self.cond:
            self.got.append((msg.topic, bytes(msg.payload)))
            self.cond.notify_all()

    def subscribe(self, *topics: str) -> None:
        for t in topics:
            done = threading.Event()
            self.c.on_subscribe = lambda *_a, done=done: done.set()
            self.c.subscribe(t, qos=1)
            assert done.wait(10)

    def publish(self, topic: str, payload: bytes) -> None:
        self.c.publish(topic, payload, qos=1).wait_for_publish(10)

    def wait_for(self, payload: bytes, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(p == payload for _, p in self.got), timeout)

    def close(self) -> None:
        self.c.disconnect()
        self.c.loop_stop()


@contextlib.contextmanager
def clients(broker: Mosquitto, *users: str):
    made = []
    try:
        for user in users:
            made.append(Client(broker, user, USERS[user]))
            assert made[-1].connected.wait(10) and made[-1].refused is None, made[-1].refused
        yield made
    finally:
        for c in made:
            c.close()


@pytest.fixture
def broker(tmp_path):
    with Mosquitto(tmp_path, users=USERS, acl_file=ACL) as b:
        yield b


def test_a_vehicle_cannot_publish_a_command_or_pose_as_another(broker):
    with clients(broker, "operator", "F1") as (op, f1):
        op.subscribe("quadfleet/field/#")
        forbidden = {
            "quadfleet/field/command": b"fleet command from F1",
            "quadfleet/field/F1/command": b"own command from F1",
            "quadfleet/field/L1/command": b"L1 command from F1",
            "quadfleet/field/L1/telemetry": b"L1 telemetry from F1",
            "quadfleet/field/L1/status": b"L1 status from F1",
            "quadfleet/other/F1/telemetry": b"another fleet",
        }
        for topic, payload in forbidden.items():
            f1.publish(topic, payload)
        f1.publish("quadfleet/field/F1/telemetry", b"sentinel")
        assert op.wait_for(b"sentinel")
        assert [p for _, p in op.got] == [b"sentinel"], op.got


def test_a_vehicle_reads_only_its_own_and_the_fleet_commands(broker):
    with clients(broker, "operator", "F1") as (op, f1):
        f1.subscribe("quadfleet/field/F1/command", "quadfleet/field/command")
        f1.subscribe("quadfleet/field/L1/command", "quadfleet/field/+/telemetry")
        op.publish("quadfleet/field/L1/command", b"for L1")
        op.publish("quadfleet/field/command", b"for the fleet")
        op.publish("quadfleet/field/F1/command", b"for F1")
        assert f1.wait_for(b"for F1")
        assert sorted(p for _, p in f1.got) == [b"for F1", b"for the fleet"], f1.got


def test_the_example_password_file_loads_and_checks_passwords(tmp_path):
    passwd = tmp_path / "passwd"
    shutil.copy(PASSWD_EXAMPLE, passwd)
    passwd.chmod(0o600)
    b = Mosquitto(tmp_path, acl_file=ACL)
    b.users = {"operator": "", "F1": ""}  # makes the config name a password file ...
    shutil.copy(passwd, b.dir / "passwd")  # ... which is the example
    with b:
        good = Client(b, "F1", "F1-example")
        bad = Client(b, "F1", "wrong")
        try:
            assert good.connected.wait(10) and good.refused is None, good.refused
            assert bad.connected.wait(10) and bad.refused is not None
        finally:
            good.close()
            bad.close()


def _fleet(tmp_path: Path, broker: Mosquitto) -> Path:
    d = minimal_fleet()
    d["fleet"]["name"] = "field"
    pw = tmp_path / "f1.pw"
    pw.write_text(USERS["F1"] + "\n")
    pw.chmod(0o600)
    d["mqtt"] = {
        "url": broker.url(),
        "username": "{vehicle}",
        "password_file": str(pw),
        "reconnect_min_s": 0.1,
        "reconnect_max_s": 0.5,
    }
    path = tmp_path / "fleet.toml"
    path.write_text(dumps(d, header="test_deploy_mosquitto"))
    return path


async def _fleet_command(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl_bridge.fleet.cli", "command", *args,
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    out, err = await proc.communicate()
    return proc.returncode, out.decode(), err.decode()


async def test_fleet_command_reaches_a_companion_through_the_acl_but_not_as_a_vehicle(
    tmp_path, broker
):
    path = _fleet(tmp_path, broker)
    op_pw = tmp_path / "op.pw"
    op_pw.write_text(USERS["operator"])
    config = load_fleet_config(path)
    async with OperatorBus(parse_mqtt_section(config), config, "F1") as bus:
        deadline = time.monotonic() + 10
        while not bus.connected and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert bus.connected, bus.stats().last_error
        await asyncio.sleep(0.3)  # subscribed
        as_op = ("--username", "operator", "--password-file", str(op_pw), "--wait-ack", "30")
        cli = asyncio.create_task(_fleet_command(str(path), "land", "--vehicle", "F1", *as_op))
        async with asyncio.timeout(30):
            command = await anext(bus.commands())  # taking it sends the ok ack
        code, out, err = await cli
        assert command.kind == "land" and command.sent_unix is not None
        assert code == 0 and out.splitlines()[-1] == "F1: land: ok", (out, err)
        as_f1 = ("--username", "F1", "--password-file", str(tmp_path / "f1.pw"))
        code, out, err = await _fleet_command(
            str(path), "land", "--vehicle", "F1", *as_f1, "--wait-ack", "2"
        )
        assert code == 1 and out.splitlines()[-1] == "F1: land: no ack within 2 s", (out, err)
        assert bus.next_command_nowait() is None  # the broker dropped it
        assert bus.stats().commands_delivered == 1
