"""The operator bus under a command flood, and signed commands, on a real Mosquitto.

No vehicle here: an ``OperatorBus`` whose caller does not read commands while the flood
arrives, so the bounded queue's rule (drop the oldest, ack it) is seen exactly.
"""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from companion.bus import build_command
from tests.fixtures.mosquitto import Mosquitto
from tests.integration.test_mqtt_bus import bus_for, until, watching, write_fleet

pytestmark = pytest.mark.timeout(180)

KEY = bytes(range(32))
F1 = "quadfleet/bus/F1/command"


@pytest.fixture
def broker(tmp_path) -> Mosquitto:
    with Mosquitto(tmp_path) as b:
        yield b


async def _acks(w, n: int, timeout: float = 60.0) -> list[dict]:
    out = []
    async with asyncio.timeout(timeout):
        while len(out) < n:
            out.append(await w.next("quadfleet/bus/F1/ack", timeout=timeout))
    return out


async def test_a_flood_keeps_the_newest_commands_and_acks_every_one(tmp_path, broker):
    n = 500
    path = write_fleet(tmp_path, broker)
    async with watching(broker) as w, bus_for(path, "F1") as bus:
        assert await until(lambda: bus.connected)
        await w.next("quadfleet/bus/F1/status")
        now = time.time()
        for k in range(n):
            kind = "hold" if k % 2 else "start"
            payload = build_command(kind, topic=F1, id=k, sent_unix=now, lifetime_s=30.0)
            await w.publish(F1, payload)
        dropped = await _acks(w, n - 16)  # the oldest: dropped, acked as such
        assert sorted(a["id"] for a in dropped) == list(range(n - 16))
        assert all(a["error"].startswith("dropped: command queue full") for a in dropped)
        queued = []
        while (cmd := bus.next_command_nowait()) is not None:
            queued.append(cmd.id)
        assert queued == list(range(n - 16, n))  # the newest 16, in order
        taken = await _acks(w, 16)  # acked ok as the caller took them: one ack each
        assert [a["id"] for a in taken] == queued and all(a["ok"] for a in taken)
        s = bus.stats()
        assert s.refused == {"overflow": n - 16} and s.acks_dropped == 0, s
        # the same commands again: every one is a replay now (within its 30 s lifetime)
        for k in (0, n - 1):
            payload = build_command("hold", topic=F1, id=k, sent_unix=now, lifetime_s=30.0)
            await w.publish(F1, payload)
        for ack in await _acks(w, 2):
            assert ack["ok"] is False and ack["error"].startswith("replay: id "), ack
        assert bus.next_command_nowait() is None


async def test_a_signed_fleet_acts_only_on_commands_signed_for_the_topic(tmp_path, broker):
    path = write_fleet(tmp_path, broker, command_auth="hmac", command_key=KEY.hex())
    async with watching(broker) as w, bus_for(path, "F1") as bus:
        assert await until(lambda: bus.connected)
        await w.next("quadfleet/bus/F1/status")
        now = time.time()

        def make(cid, key=KEY, topic=F1, sent=now):
            return build_command(
                "land", topic=topic, id=cid, sent_unix=sent, lifetime_s=None, key=key
            )

        await w.publish(F1, make("unsigned", key=None))
        await w.publish(F1, make("forged", key=bytes(32)))
        await w.publish(F1, make("elsewhere", topic="quadfleet/bus/command"))
        await w.publish(F1, json.dumps({"command": "land", "id": "bare"}).encode())
        await w.publish(F1, make("stale", sent=now - 60.0))
        await w.publish(F1, make("good"))
        acks = {a["id"]: a for a in await _acks(w, 5)}
        assert await until(lambda: bus.stats().queued == 1)
        assert bus.next_command_nowait().id == "good" and bus.next_command_nowait() is None
        acks.update({a["id"]: a for a in await _acks(w, 1)})
        assert acks["good"]["ok"] is True
        assert acks["unsigned"]["error"].startswith("unsigned: this fleet requires signed")
        for cid in ("forged", "elsewhere", "bare"):
            assert acks[cid]["error"].startswith("unsigned" if cid == "bare" else "bad sig")
        assert acks["stale"]["error"].startswith("stale: sent 60")
