"""The live side: one MQTT subscriber feeding :class:`LiveFleet`, and operator commands.

The subscriber reconnects for ever with the bus's jittered backoff (a broker down or coming
back never stops the view); the page shows whether it is connected and the last error.
Commands go through :func:`sitl_bridge.fleet.command.send_command`, the one operator path
(stamped, and signed when the fleet's ``[mqtt]`` requires it), each in its own task so a
vehicle that does not answer holds up nothing.
"""

from __future__ import annotations

import asyncio
import os
import random
import secrets
import time
from collections import deque
from dataclasses import dataclass

import aiomqtt

from companion.bus.bus import Backoff, tls_parameters
from companion.bus.settings import MqttSettings
from companion.config import FleetConfig
from sitl_bridge.fleet.command import send_command
from sitl_bridge.fleet.view.model import LiveFleet


@dataclass
class BrokerState:
    """The view's own connection to the broker (shown in the page's header)."""

    url: str
    connected: bool = False
    error: str = ""


@dataclass(frozen=True)
class CommandRules:
    """How the view's commands are sent."""

    lifetime_s: float
    """Each command's lifetime (``[mqtt] command_lifetime_s`` unless ``--lifetime``)."""
    wait_ack_s: float
    """How long to wait for the acks before showing the silent vehicles."""


class LatestTelemetryQueue(asyncio.Queue):
    """aiomqtt's incoming queue, keeping one telemetry message per vehicle.

    When the view falls behind (a loaded machine, a burst), a vehicle's newer telemetry
    replaces its older one still waiting, in place, so the backlog is bounded by the fleet's
    size and what is drawn is never older than one round of the queue. Status and acks are
    never dropped and keep their order. (``_init``/``_put``/``_get``/``_qsize`` are the hooks
    asyncio's own LifoQueue and PriorityQueue use.)"""

    def _init(self, maxsize: int) -> None:
        self._queue: deque = deque()
        self._latest: dict[str, object] = {}
        self.superseded = 0

    def _qsize(self) -> int:
        return len(self._queue)

    def _put(self, message) -> None:
        topic = message.topic.value
        if not topic.endswith("/telemetry"):
            self._queue.append(message)
        elif topic in self._latest:
            self._latest[topic] = message
            self.superseded += 1
        else:
            self._latest[topic] = message
            self._queue.append(topic)

    def _get(self):
        item = self._queue.popleft()
        return self._latest.pop(item) if isinstance(item, str) else item


class Live:
    """The live fleet: model, broker connection, command sender."""

    def __init__(
        self, config: FleetConfig, settings: MqttSettings, fleet: LiveFleet, rules: CommandRules
    ) -> None:
        self.config = config
        self.settings = settings
        self.fleet = fleet
        self.rules = rules
        scheme = "mqtts" if settings.tls else "mqtt"
        self.broker = BrokerState(f"{scheme}://{settings.host}:{settings.port}")
        self.changed = asyncio.Event()
        self._tasks: set[asyncio.Task] = set()
        self._queue_now: LatestTelemetryQueue | None = None
        self._superseded_before = 0

    async def monitor(self) -> None:
        """Subscribe to the fleet's telemetry, status and acks; reconnect for ever."""
        s = self.settings
        backoff = Backoff(max(0.2, s.reconnect_min_s), max(1.0, s.reconnect_max_s), random.Random())
        prefix = f"quadfleet/{self.config.fleet.name}/+"
        while True:
            try:
                async with self._client() as client:
                    for kind in ("status", "telemetry", "ack"):
                        qos = 0 if kind == "telemetry" else 1
                        await client.subscribe(f"{prefix}/{kind}", qos=qos)
                    self.broker.connected, self.broker.error = True, ""
                    backoff.reset()
                    self.changed.set()
                    async for message in client.messages:
                        payload = message.payload
                        if not isinstance(payload, bytes | bytearray):
                            payload = b"" if payload is None else str(payload).encode()
                        if self.fleet.on_message(message.topic.value, bytes(payload), time.time()):
                            self.changed.set()

            except aiomqtt.MqttError as exc:
                self.broker.connected = False
                self.broker.error = " ".join(str(exc).split())[:200] or type(exc).__name__
                self.changed.set()
            await asyncio.sleep(backoff.next())

    @property
    def superseded(self) -> int:
        """Telemetry replaced by a newer message of its vehicle before it was read."""
        now = 0 if self._queue_now is None else self._queue_now.superseded
        return self._superseded_before + now

    def _queue(self, maxsize: int = 0) -> LatestTelemetryQueue:
        """aiomqtt's ``queue_type``: one queue per connection, its count kept."""
        self._superseded_before = self.superseded
        self._queue_now = LatestTelemetryQueue(maxsize)
        return self._queue_now

    def _client(self) -> aiomqtt.Client:
        s = self.settings
        tls = tls_parameters(s)
        return aiomqtt.Client(
            s.host,
            s.port,
            username=s.username,
            password=s.password,
            identifier=f"quadfleet-view-{os.getpid()}-{secrets.token_hex(3)}",
            keepalive=10,
            timeout=10.0,
            tls_params=tls,
            queue_type=self._queue,  # type: ignore[arg-type]
        )

    def command(self, action: str, vehicle: str | None) -> None:
        """Send in the background; the command log in the snapshots shows it and its acks."""
        task = asyncio.get_running_loop().create_task(self._command(action, vehicle))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _command(self, action: str, vehicle: str | None) -> None:
        def sent(command_id, _topic, _signed, *_):
            self.fleet.note_sent(command_id, action, vehicle, time.time())
            self.changed.set()

        try:
            command_id, acks = await send_command(
                self.config,
                self.settings,
                action,
                vehicle,
                lifetime_s=self.rules.lifetime_s,
                wait_ack_s=self.rules.wait_ack_s,
                on_sent=sent,
            )
            self.fleet.note_finished(command_id, acks)
        except aiomqtt.MqttError as exc:
            error = " ".join(str(exc).split())[:200] or type(exc).__name__
            self.fleet.note_failed(action, vehicle, f"not sent: broker: {error}", time.time())
        self.changed.set()
