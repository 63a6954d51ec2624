"""The operator bus against a real Mosquitto broker started per test (tests/fixtures/mosquitto.py).

Telemetry, retained status and last will, typed and acked commands, malformed ones refused,
the broker dying and coming back while the caller never waits, password auth and TLS.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import aiomqtt
import pytest

from companion.bus import CommandKind, OperatorBus, parse_mqtt_section
from companion.config import load_fleet_config
from tests.conftest import REPO
from tests.fixtures.mosquitto import Mosquitto

pytestmark = pytest.mark.timeout(120)

FLEET_TOML = """
[fleet]
name = "bus"
safety_distance_m = 0.3

[controller]
rate_hz = 50.0

[mqtt]
{mqtt}

[mission]
duration_s = 20.0

[[mission.formations]]
name = "line"
start_s = 0.0
offsets = {{ L1 = [1.0, 0.0, 0.0], L2 = [-1.0, 0.0, 0.0] }}

[[mission.formations]]
name = "wide"
start_s = 10.0
offsets = {{ L1 = [2.0, 0.0, 0.0], L2 = [-2.0, 0.0, 0.0] }}

[[vehicles]]
id = "L1"
role = "leader"
initial = [1.0, 0.0, 0.0, 0.0]

[[vehicles]]
id = "L2"
role = "leader"
initial = [-1.0, 0.0, 0.0, 0.0]

[[vehicles]]
id = "F1"
role = "follower"
neighbours = ["L1", "L2"]
initial = [0.0, -1.0, 0.0, 0.0]
"""


def write_fleet(tmp_path: Path, broker: Mosquitto, **mqtt) -> Path:
    """A fleet file on disk whose [mqtt] points at ``broker``."""
    table = {
        "url": broker.url(),
        "reconnect_min_s": 0.1,
        "reconnect_max_s": 0.5,
        "keepalive_s": 5,
        **mqtt,
    }
    lines = [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML.format(mqtt="\n".join(lines)))
    return path


@pytest.fixture
def broker(tmp_path) -> Mosquitto:
    with Mosquitto(tmp_path) as b:
        yield b


@contextlib.asynccontextmanager
async def bus_for(path: Path, vehicle: str = "L1", **kw) -> AsyncIterator[OperatorBus]:
    config = load_fleet_config(path)
    async with OperatorBus(parse_mqtt_section(config), config, vehicle, **kw) as bus:
        yield bus


class Watcher:
    """A plain aiomqtt subscriber collecting messages into one queue per topic."""

    def __init__(self, client: aiomqtt.Client) -> None:
        self.client = client
        self.topics: dict[str, asyncio.Queue[aiomqtt.Message]] = {}

    def queue(self, topic: str) -> asyncio.Queue[aiomqtt.Message]:
        return self.topics.setdefault(topic, asyncio.Queue())

    def put(self, msg: aiomqtt.Message) -> None:
        self.queue(msg.topic.value).put_nowait(msg)

    async def next(self, topic: str, timeout: float = 10.0, where=lambda body: True) -> dict:
        """The next message on ``topic`` (skipping those ``where`` rejects)."""
        queue = self.queue(topic)
        async with asyncio.timeout(timeout):
            while True:
                body = json.loads((await queue.get()).payload)
                if where(body):
                    return body

    async def publish(self, topic: str, payload, **kw) -> None:
        await self.client.publish(topic, payload, qos=1, **kw)


@contextlib.asynccontextmanager
async def watching(broker: Mosquitto, topic: str = "quadfleet/#", **kw) -> AsyncIterator[Watcher]:
    async with aiomqtt.Client(broker.host, broker.port, **kw) as client:
        watcher = Watcher(client)
        await client.subscribe(topic, qos=1)

        async def pump() -> None:
            with contextlib.suppress(aiomqtt.MqttError):
                async for msg in client.messages:
                    watcher.put(msg)

        task = asyncio.create_task(pump())
        try:
            yield watcher
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)


def stamp(payload: bytes) -> bytes:
    """A hand-written command with the fleet-time stamp the bus requires by default."""
    return json.dumps({**json.loads(payload), "sent_unix": time.time()}).encode()


async def until(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return predicate()


def telemetry(t: float) -> dict:
    return {
        "t": t,
        "mode": "formation",
        "position": [1.0, 2.0, 3.0],
        "sigma": [0.1, math.nan, 0.0, 0.0],
        "mesh": {"lost": [], "p99_ms": 0.4},
    }


# -- telemetry and status --------------------------------------------------------------------


TELEMETRY_HZ = 10.0


async def test_telemetry_arrives_rate_limited_and_strict_json(tmp_path, broker) -> None:
    """The rate is judged over the time this test measured, not a nominal window: a starved
    box stretches the window (fewer offers, later sends) and the bounds stretch with it."""
    path = write_fleet(tmp_path, broker, telemetry_hz=TELEMETRY_HZ)
    topic = "quadfleet/bus/L1/telemetry"
    async with watching(broker, topic) as w, bus_for(path) as bus:
        assert await until(lambda: bus.connected)
        k, t0 = 0, time.monotonic()
        # Offer at up to 200 Hz until at least 1.5 s have passed and three times what the limit
        # allows was offered (so a publisher that sends every offer cannot pass the upper bound).
        while (elapsed := time.monotonic() - t0) < 1.5 or k < 3 * (TELEMETRY_HZ * elapsed + 2):
            assert elapsed < 60.0, f"only {k} offers in {elapsed:.1f} s: box too starved"
            assert await bus.publish_telemetry(telemetry(k * 0.01))
            k += 1
            await asyncio.sleep(0.005)
        offered_s = time.monotonic() - t0
        queue = w.queue(topic)
        drained = lambda: bus.stats().telemetry_published + bus.stats().telemetry_replaced == k  # noqa: E731
        assert await until(lambda: drained() and queue.qsize() >= bus.stats().telemetry_published)
        span_s = time.monotonic() - t0  # the first and the last send both lie inside it
        got = [queue.get_nowait() for _ in range(queue.qsize())]
    # Sends are at least a period apart (the limiter's own clock is this one): n <= hz span + 1.
    assert len(got) <= TELEMETRY_HZ * span_s + 2, (len(got), span_s, k)
    # A working publisher starved to a quarter of its rate still meets this; one that stops after
    # its first send, or only sends when woken, does not.
    assert len(got) >= max(3, 0.25 * TELEMETRY_HZ * offered_s), (len(got), offered_s, k)
    body = json.loads(got[-1].payload, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert body["vehicle"] == "L1" and body["fleet"] == "bus" and body["mode"] == "formation"
    assert body["sigma"] == [0.1, None, 0.0, 0.0]
    assert body["t"] == (k - 1) * 0.01  # keep-latest: the last offer is sent, not a backlog
    seqs = [json.loads(m.payload)["seq"] for m in got]
    assert seqs == sorted(seqs) and seqs[-1] == k
    assert bus.stats().telemetry_published == len(got)


async def test_invalid_telemetry_is_refused_without_raising(tmp_path, broker) -> None:
    async with bus_for(write_fleet(tmp_path, broker)) as bus:
        assert await bus.publish_telemetry({"t": 0.0}) is False
        assert await bus.set_status(mode=object()) is False
        assert bus.stats().telemetry_invalid == 2
        assert "telemetry.mode: missing" in bus.stats().last_error or "status" in (
            bus.stats().last_error
        )


async def test_status_is_retained_and_clean_exit_says_offline(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    async with bus_for(path) as bus:
        assert await until(lambda: bus.connected)
        await bus.set_status(mode="hold")
        # A late subscriber gets the retained status.
        async with watching(broker, "quadfleet/bus/L1/status") as w:
            status = await w.next("quadfleet/bus/L1/status", where=lambda b: "mode" in b)
        assert status["status"] == "online" and status["mode"] == "hold"
    async with watching(broker, "quadfleet/bus/L1/status") as w:
        status = await w.next("quadfleet/bus/L1/status")
    assert status["status"] == "offline" and status["clean"] is True


CLIENT = """
import asyncio, sys
from companion.bus import OperatorBus, parse_mqtt_section
from companion.config import load_fleet_config

async def main():
    config = load_fleet_config(sys.argv[1])
    async with OperatorBus(parse_mqtt_section(config), config, "F1") as bus:
        while not bus.connected:
            await asyncio.sleep(0.01)
        print("connected", flush=True)
        await asyncio.sleep(120)

asyncio.run(main())
"""


async def test_last_will_offline_when_the_process_is_killed(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", CLIENT, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=REPO,
    )
    try:
        line = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), 30)
        assert line.strip() == b"connected", proc.stderr.read().decode()
        async with watching(broker, "quadfleet/bus/F1/status") as w:
            online = await w.next("quadfleet/bus/F1/status")
            assert online["status"] == "online"
            proc.send_signal(signal.SIGKILL)  # no DISCONNECT: the broker sends the will
            proc.wait(10)
            offline = await w.next("quadfleet/bus/F1/status", timeout=15)
        assert offline == {**offline, "status": "offline", "vehicle": "F1", "clean": False}
        # ... and it is retained for whoever looks later.
        async with watching(broker, "quadfleet/bus/F1/status") as w:
            assert (await w.next("quadfleet/bus/F1/status"))["status"] == "offline"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


# -- commands --------------------------------------------------------------------------------


async def test_land_command_arrives_typed_and_is_acked(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    async with watching(broker) as w, bus_for(path, "F1") as bus:
        assert await until(lambda: bus.connected)
        await w.next("quadfleet/bus/F1/status")  # subscribed by now
        commands = bus.commands()
        await w.publish("quadfleet/bus/F1/command", stamp(b'{"command": "land", "id": "r1"}'))
        cmd = await asyncio.wait_for(anext(commands), 10)
        assert (cmd.kind, cmd.id, cmd.fleet_wide) == (CommandKind.LAND, "r1", False)
        ack = await w.next("quadfleet/bus/F1/ack")
        assert ack == {"vehicle": "F1", "id": "r1", "command": "land", "ok": True, "error": None}
        await w.publish(
            "quadfleet/bus/command",
            stamp(b'{"command": "formation", "formation": "wide", "id": 7}'),
        )
        cmd = await asyncio.wait_for(anext(commands), 10)
        assert (cmd.kind, cmd.formation, cmd.fleet_wide, cmd.id) == (
            CommandKind.FORMATION,
            "wide",
            True,
            7,
        )
        assert (await w.next("quadfleet/bus/F1/ack"))["ok"] is True


async def test_the_app_can_ack_with_its_own_verdict(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    async with watching(broker) as w, bus_for(path, "F1", auto_ack=False) as bus:
        assert await until(lambda: bus.connected)
        await w.next("quadfleet/bus/F1/status")
        await w.publish("quadfleet/bus/F1/command", stamp(b'{"command": "start", "id": "s"}'))
        cmd = await asyncio.wait_for(anext(bus.commands()), 10)
        await bus.ack(cmd, False, "not armed: preflight check failed")
        ack = await w.next("quadfleet/bus/F1/ack")
        assert ack["ok"] is False and ack["error"] == "not armed: preflight check failed"


MALFORMED = [
    b"land",
    b"",
    b"[1]",
    b'{"command": 5, "id": "a"}',
    b'{"command": "fly", "id": "b"}',
    b'{"command": "land", "speed": 3}',
    b'{"command": "formation", "formation": "circle"}',
    b'{"command": "land", "id": true}',
    b"\xff\xfe",
    b"[" * 2000 + b"]" * 2000,
    b'{"command": "land", "pad": "' + b"x" * 8000 + b'"}',
]


async def test_malformed_commands_get_error_acks_and_deliver_nothing(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    async with watching(broker) as w, bus_for(path, "F1") as bus:
        assert await until(lambda: bus.connected)
        await w.next("quadfleet/bus/F1/status")
        for payload in MALFORMED:
            await w.publish("quadfleet/bus/F1/command", payload)
        await w.publish("quadfleet/bus/command", stamp(b'{"command": "hold", "id": "sentinel"}'))
        cmd = await asyncio.wait_for(anext(bus.commands()), 10)
        assert cmd.id == "sentinel"  # nothing malformed got through before it
        assert bus.next_command_nowait() is None
        acks = []
        while True:
            ack = await w.next("quadfleet/bus/F1/ack")
            if ack["id"] == "sentinel":
                break
            acks.append(ack)
        assert len(acks) == len(MALFORMED)
        assert all(a["ok"] is False and a["error"] and "\n" not in a["error"] for a in acks)
        errors = [a["error"] for a in acks]
        assert errors[0].startswith("not JSON") and errors[-1].startswith("oversize")
        assert acks[4]["id"] == "b" and acks[4]["command"] == "fly"
        assert bus.stats().commands_rejected == len(MALFORMED)


async def test_retained_commands_are_ignored(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker)
    async with watching(broker) as w:
        await w.publish(
            "quadfleet/bus/F1/command", b'{"command": "land", "id": "old"}', retain=True
        )
        async with bus_for(path, "F1") as bus:
            ack = await w.next("quadfleet/bus/F1/ack")
            assert ack["id"] is None and "retained commands are ignored" in ack["error"]
            assert bus.next_command_nowait() is None
        await w.publish("quadfleet/bus/F1/command", b"", retain=True)  # clear it


# -- the broker going away -------------------------------------------------------------------


async def test_broker_restart_reconnects_and_the_caller_never_blocks(tmp_path, broker) -> None:
    path = write_fleet(tmp_path, broker, telemetry_hz=20)
    worst = 0.0
    calls = 0
    stop = asyncio.Event()

    async def control_loop(bus: OperatorBus) -> None:
        nonlocal worst, calls
        k = 0
        while not stop.is_set():
            t0 = time.perf_counter()
            await bus.publish_telemetry(telemetry(k * 0.01))
            worst = max(worst, time.perf_counter() - t0)
            calls += 1
            k += 1
            await asyncio.sleep(0.01)

    async with bus_for(path, "F1") as bus:
        loop_task = asyncio.create_task(control_loop(bus))
        try:
            assert await until(lambda: bus.connected)
            async with watching(broker, "quadfleet/bus/F1/telemetry") as w:
                await w.next("quadfleet/bus/F1/telemetry")
            broker.stop(kill=True)
            assert await until(lambda: not bus.connected, 10)
            calls_before = calls
            await asyncio.sleep(1.5)  # the broker is down; the control loop goes on
            assert calls - calls_before > 50
            restarted = time.time()
            broker.start()
            assert await until(lambda: bus.connected, 15)
            async with watching(broker) as w:
                body = await w.next(
                    "quadfleet/bus/F1/telemetry", where=lambda b: b["wall_time"] > restarted
                )
                assert body["mode"] == "formation"
                status = await w.next("quadfleet/bus/F1/status")  # republished (no persistence)
                assert status["status"] == "online"
                await w.publish(
                    "quadfleet/bus/F1/command", stamp(b'{"command": "land", "id": "z"}')
                )
                cmd = await asyncio.wait_for(anext(bus.commands()), 10)
                assert cmd.kind is CommandKind.LAND
            assert bus.stats().connects == 2
        finally:
            stop.set()
            await loop_task
    print(f"\nmax publish_telemetry call {worst * 1e6:.0f} µs over {calls} calls")
    assert worst < 0.1  # the call never waits on the network (it takes µs; margin for a busy box)


# -- authentication and TLS ------------------------------------------------------------------


async def test_username_password(tmp_path) -> None:
    with Mosquitto(tmp_path, users={"drone": "s3cret", "ops": "0ps"}) as broker:
        pw = tmp_path / "pw"
        pw.write_text("s3cret\n")
        pw.chmod(0o600)
        path = write_fleet(tmp_path, broker, username="drone", password_file=str(pw))
        async with watching(broker, username="ops", password="0ps") as w, bus_for(path) as bus:
            assert (await w.next("quadfleet/bus/L1/status"))["status"] == "online"
            assert bus.connected
        bad = write_fleet(tmp_path, broker, username="drone", password="wrong")
        async with bus_for(bad) as bus:
            await asyncio.sleep(1.5)
            assert not bus.connected
            assert "author" in bus.stats().last_error.lower(), bus.stats().last_error
            assert await bus.publish_telemetry(telemetry(0.0))  # still never blocks


async def test_tls_with_client_certificate(tmp_path) -> None:
    with Mosquitto(tmp_path, tls=True) as broker:
        path = write_fleet(
            tmp_path,
            broker,
            ca_file=str(broker.ca_file),
            cert_file=str(broker.client_cert),
            key_file=str(broker.client_key),
        )
        tls = aiomqtt.TLSParameters(
            ca_certs=str(broker.ca_file),
            certfile=str(broker.client_cert),
            keyfile=str(broker.client_key),
        )
        async with watching(broker, tls_params=tls) as w, bus_for(path) as bus:
            assert await until(lambda: bus.connected)
            await bus.publish_telemetry(telemetry(1.0))
            assert (await w.next("quadfleet/bus/L1/telemetry"))["t"] == 1.0


# paho-mqtt 2.x leaves the TLS socket of a failed handshake to the garbage collector.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
async def test_tls_refuses_an_untrusted_broker(tmp_path) -> None:
    with Mosquitto(tmp_path, tls=True) as broker:
        # Without the fleet's CA the broker's certificate is not trusted: no connection.
        untrusted = write_fleet(tmp_path, broker)
        async with bus_for(untrusted) as bus:
            await asyncio.sleep(1.5)
            assert not bus.connected
            assert "certificate" in bus.stats().last_error.lower(), bus.stats().last_error
