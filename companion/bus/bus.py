"""The operator bus: telemetry out, commands in, over MQTT (aiomqtt); flight never waits on it.

``async with OperatorBus(settings, fleet, "F1") as bus:`` returns at once and keeps a
connection to the broker in a background task, reconnecting for ever with jittered exponential
backoff. Nothing the caller does awaits the network:

- :meth:`OperatorBus.publish_telemetry` validates and serialises now, then leaves the payload in
  a keep-latest slot that the publisher task sends at most ``telemetry_hz`` times a second.
  While disconnected only the newest telemetry is kept (older ones are counted as replaced).
- Commands arrive validated through :meth:`OperatorBus.commands` (or
  :meth:`OperatorBus.next_command_nowait`); anything malformed, unsigned when signatures are
  required, stale or replayed gets an error ack and never reaches the caller
  (:class:`companion.bus.gate.CommandGate`). The queue is bounded and drops the oldest (acked
  as an error), so a flood leaves the newest commands, never a backlog. Acks wait in a small
  queue (newest 2048 kept) until they can be sent, interleaved with telemetry.
- The retained status topic says ``online`` while connected and carries the last will
  ``offline`` if the process or its link dies; a clean exit publishes ``offline`` itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
from collections import deque
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import aiomqtt

from companion.bus.gate import CommandGate
from companion.bus.messages import (
    MAX_TELEMETRY_BYTES,
    Command,
    CommandError,
    TelemetryError,
    Topics,
    ack_payload,
    dumps,
    json_safe,
    parse_command,
    telemetry_body,
)
from companion.bus.settings import MqttSettings
from companion.config import FleetConfig

log = logging.getLogger(__name__)

_ACK_BACKLOG = 2048
"""Acks kept while they cannot be sent (newest kept): a 1,000-command flood is answered."""
_ACKS_PER_ROUND = 32
"""Acks sent before telemetry gets its turn, so a flood of commands cannot starve it."""
_STABLE_S = 10.0  # a connection that lasted this long resets the backoff
_CLOSE_TIMEOUT_S = 2.0


class Backoff:
    """Delays before reconnecting: doubling from ``lo`` to ``hi``, each drawn in [d/2, d]."""

    def __init__(self, lo: float, hi: float, rng: random.Random) -> None:
        self.lo, self.hi, self._rng = lo, hi, rng
        self.attempt = 0

    def next(self) -> float:
        d = min(self.hi, self.lo * 2.0 ** min(self.attempt, 60))
        self.attempt += 1
        return self._rng.uniform(d / 2.0, d)

    def reset(self) -> None:
        self.attempt = 0


@dataclass(frozen=True)
class BusStats:
    """Counters since the bus started (for telemetry, logs and tests)."""

    connected: bool
    """Connected to the broker now."""
    connects: int
    """Successful connections (the first one included)."""
    telemetry_published: int
    """Telemetry messages handed to the broker."""
    telemetry_replaced: int
    """Telemetry overwritten in the keep-latest slot before it could be sent."""
    telemetry_invalid: int
    """publish_telemetry calls refused by the schema."""
    commands_delivered: int
    """Valid commands queued for the caller."""
    commands_rejected: int
    """Commands refused (malformed, unknown, retained, unsigned, stale, replayed, dropped)."""
    acks_published: int
    """Acks handed to the broker."""
    acks_dropped: int
    """Acks lost because the backlog overflowed while disconnected."""
    last_error: str
    """Last connection or validation problem, one line ("" if none)."""
    refused: Mapping[str, int] = field(default_factory=dict)
    """Refused commands by reason: malformed, retained, overflow (dropped as the oldest of a
    full queue) and the gate's (unsigned, bad_signature, unstamped, stale, future, replay,
    replay_cache_full)."""
    queued: int = 0
    """Commands waiting for the caller now."""


class OperatorBus:
    """One vehicle's MQTT client; an async context manager owning the connection task."""

    def __init__(
        self,
        settings: MqttSettings,
        fleet: FleetConfig,
        vehicle_id: str,
        *,
        auto_ack: bool = True,
        command_queue: int = 16,
        seed: int | None = None,
    ) -> None:
        """``auto_ack``: ack ``ok`` as a valid command is handed to the caller. Pass False to ack
        yourself with :meth:`ack` once the state machine has accepted or refused it."""
        fleet.vehicle(vehicle_id)  # refuses an id that is not in the fleet
        self.settings = settings
        self.vehicle_id = vehicle_id
        self.fleet_name = fleet.fleet.name
        self.topics = Topics(fleet.fleet.name, vehicle_id)
        self.client_id = settings.client_identifier(fleet.fleet.name, vehicle_id)
        self._formations = tuple(f.name for f in fleet.mission.formations)
        self._auto_ack = auto_ack
        self._rng = random.Random(seed)
        self._commands: deque[Command] = deque()
        self._queue_limit = command_queue
        self._command_ready = asyncio.Event()
        self.gate = CommandGate(settings)
        self._refused: dict[str, int] = {}
        self._acks: deque[bytes] = deque(maxlen=_ACK_BACKLOG)
        self._telemetry: bytes | None = None
        self._telemetry_seq = 0
        self._status: dict[str, Any] = {}
        self._status_dirty = True
        self._wake = asyncio.Event()
        self._client: aiomqtt.Client | None = None
        self._tasks: asyncio.TaskGroup | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._connects = 0
        self._telemetry_published = self._telemetry_replaced = self._telemetry_invalid = 0
        self._delivered = self._rejected = self._acks_published = self._acks_dropped = 0
        self._last_error = ""
        self._closing = False

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> OperatorBus:
        self._tasks = asyncio.TaskGroup()
        await self._tasks.__aenter__()
        self._supervisor = self._tasks.create_task(
            self._supervise(), name=f"mqtt-{self.vehicle_id}"
        )
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        client = self._client
        if client is not None:
            with contextlib.suppress(Exception, TimeoutError):
                async with asyncio.timeout(_CLOSE_TIMEOUT_S):
                    while self._acks and self._client is not None:
                        await asyncio.sleep(0.01)  # the last verdicts go out first
                    await client.publish(
                        self.topics.status,
                        self._status_payload("offline", clean=True),
                        qos=1,
                        retain=True,
                    )
        self._closing = True
        self._wake.set()  # a publisher that swallowed its cancel sees _closing and returns
        for _ in range(3) if self._supervisor is not None else ():
            # Cancelling lets aiomqtt send DISCONNECT (so the will is not published); a broker
            # that no longer answers gets another cancel rather than holding up shutdown. On
            # 3.11 aiomqtt's asyncio.wait_for can swallow a cancel: _closing ends the loop then.
            self._supervisor.cancel()
            done, _ = await asyncio.wait({self._supervisor}, timeout=_CLOSE_TIMEOUT_S)
            if done:
                break
        if self._tasks is not None:
            tasks, self._tasks = self._tasks, None
            await tasks.__aexit__(None, None, None)

    @property
    def connected(self) -> bool:
        return self._client is not None

    def stats(self) -> BusStats:
        return BusStats(
            self.connected,
            self._connects,
            self._telemetry_published,
            self._telemetry_replaced,
            self._telemetry_invalid,
            self._delivered,
            self._rejected,
            self._acks_published,
            self._acks_dropped,
            self._last_error,
            {**self._refused, **self.gate.refused},
            len(self._commands),
        )

    # -- the caller's side (none of these wait for the network) ------------------------------

    async def publish_telemetry(self, data: Mapping[str, Any]) -> bool:
        """Queue telemetry (keep-latest). False, counted and logged, if it breaks the schema."""
        try:
            body = telemetry_body(data)
            self._telemetry_seq += 1
            envelope = {
                "vehicle": self.vehicle_id,
                "fleet": self.fleet_name,
                "seq": self._telemetry_seq,
                "wall_time": time.time(),
                **body,
            }
            payload = dumps(envelope)
            if len(payload) > MAX_TELEMETRY_BYTES:
                raise TelemetryError(f"telemetry: {len(payload)} bytes is over the limit")
        except TelemetryError as exc:
            self._telemetry_invalid += 1
            if str(exc) != self._last_error:
                log.warning("mqtt: telemetry refused: %s", exc)
            self._last_error = str(exc)
            return False
        if self._telemetry is not None:
            self._telemetry_replaced += 1
        self._telemetry = payload
        self._wake.set()
        return True

    async def set_status(self, **fields: Any) -> bool:
        """Extra fields of the retained status (e.g. ``mode="hold"``), republished at once.

        False (counted with the invalid telemetry) when a value is not JSON data."""
        try:
            clean = json_safe(fields, "status")
        except TelemetryError as exc:
            self._telemetry_invalid += 1
            self._last_error = str(exc)
            return False
        self._status.update(clean)
        self._status_dirty = True
        self._wake.set()
        return True

    async def commands(self) -> AsyncIterator[Command]:
        """Valid commands, in arrival order, for as long as the bus runs."""
        while True:
            while not self._commands:
                self._command_ready.clear()
                await self._command_ready.wait()
            yield self._take()

    def next_command_nowait(self) -> Command | None:
        """The oldest waiting command, or None (for a control loop that polls)."""
        return self._take() if self._commands else None

    def _take(self) -> Command:
        command = self._commands.popleft()
        if self._auto_ack:  # "ok" = handed to the caller; a dropped one got its error instead
            self.ack_nowait(command, True)
        return command

    async def ack(self, command: Command, ok: bool, error: str | None = None) -> None:
        """Answer a command (when ``auto_ack`` is off, or to report a later refusal)."""
        self.ack_nowait(command, ok, error)

    def ack_nowait(self, command: Command, ok: bool, error: str | None = None) -> None:
        """:meth:`ack` for synchronous callers (a state machine's verdict callback)."""
        self._queue_ack(ack_payload(self.vehicle_id, command.id, command.kind.value, ok, error))

    # -- the connection ----------------------------------------------------------------------

    def _make_client(self) -> aiomqtt.Client:
        s = self.settings
        tls = tls_parameters(s)
        return aiomqtt.Client(
            s.host,
            s.port,
            username=s.user_name(self.fleet_name, self.vehicle_id),
            password=s.password,
            identifier=self.client_id,
            will=aiomqtt.Will(
                self.topics.status, self._status_payload("offline", clean=False), 1, True
            ),
            keepalive=s.keepalive_s,
            timeout=float(min(10, s.keepalive_s)),
            tls_params=tls,
            logger=log,
        )

    async def _supervise(self) -> None:
        loop = asyncio.get_running_loop()
        backoff = Backoff(self.settings.reconnect_min_s, self.settings.reconnect_max_s, self._rng)
        while not self._closing:
            up_since: float | None = None
            try:
                async with self._make_client() as client:
                    up_since = loop.time()
                    self._connects += 1
                    await client.subscribe(self.topics.fleet_command, qos=1)
                    await client.subscribe(self.topics.command, qos=1)
                    self._client = client
                    self._status_dirty = True
                    self._wake.set()
                    log.info("mqtt: connected to %s:%d", self.settings.host, self.settings.port)
                    async with asyncio.TaskGroup() as group:
                        group.create_task(self._receive(client))
                        group.create_task(self._publish(client))
            except Exception as exc:  # MqttError, OSError, or a group of them: retry
                message = _first_error(exc)
                if message != self._last_error:
                    log.warning("mqtt: %s; reconnecting with backoff", message)
                self._last_error = message
            finally:
                self._client = None
            if up_since is not None and loop.time() - up_since >= _STABLE_S:
                backoff.reset()
            await asyncio.sleep(backoff.next())

    async def _receive(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            self._on_message(message)

    def _on_message(self, message: aiomqtt.Message) -> None:
        topic = message.topic.value
        if topic not in (self.topics.command, self.topics.fleet_command):
            return
        payload = message.payload
        if not isinstance(payload, bytes | bytearray):
            payload = b"" if payload is None else str(payload).encode()
        now = time.time()
        try:
            if message.retain:
                self._count("retained")
                raise CommandError("retained commands are ignored (clear the retained message)")
            try:
                command = parse_command(
                    bytes(payload),
                    formations=self._formations,
                    fleet_wide=topic == self.topics.fleet_command,
                    received_unix=now,
                )
            except CommandError:
                self._count("malformed")
                raise
            self.gate.admit(command, topic, now)
        except CommandError as exc:
            self._rejected += 1
            self._queue_ack(ack_payload(self.vehicle_id, exc.id, exc.command, False, str(exc)))
            return
        if len(self._commands) >= self._queue_limit:
            oldest = self._commands.popleft()  # the newest command matters, not a backlog
            self._rejected += 1
            self._count("overflow")
            self.ack_nowait(oldest, False, "dropped: command queue full, newer commands came")
        self._commands.append(command)
        self._command_ready.set()
        self._delivered += 1

    def _count(self, reason: str) -> None:
        self._refused[reason] = self._refused.get(reason, 0) + 1

    def _queue_ack(self, payload: bytes) -> None:
        if len(self._acks) == self._acks.maxlen:
            self._acks_dropped += 1
        self._acks.append(payload)
        self._wake.set()

    def _status_payload(self, status: str, **extra: Any) -> bytes:
        body = {
            "status": status,
            "vehicle": self.vehicle_id,
            "fleet": self.fleet_name,
            "wall_time": time.time(),
        }
        if status == "online":
            body.update(self._status)
        body.update(extra)
        return dumps(body)

    async def _publish(self, client: aiomqtt.Client) -> None:
        """Sends status, acks and (rate-limited) telemetry whenever there is something new."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.settings.telemetry_hz
        next_telemetry = 0.0
        while not self._closing:  # not only a cancel: aiomqtt's wait_for may swallow one
            timeout = None
            if self._telemetry is not None:
                timeout = max(0.0, next_telemetry - loop.time())
            if timeout != 0.0:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(timeout):
                        await self._wake.wait()
            self._wake.clear()
            if self._status_dirty:
                self._status_dirty = False
                await client.publish(
                    self.topics.status, self._status_payload("online"), qos=1, retain=True
                )
            if self._acks:
                await self._publish_acks(client)
            now = loop.time()
            if self._telemetry is not None and now >= next_telemetry:
                payload, self._telemetry = self._telemetry, None
                await client.publish(self.topics.telemetry, payload, qos=self.settings.qos)
                self._telemetry_published += 1
                next_telemetry = now + period

    async def _publish_acks(self, client: aiomqtt.Client) -> None:
        """Up to 32 acks in flight at once (in order: paho sends them as they are issued), so a
        flood is answered at one broker round trip per batch, not per ack."""
        batch = [self._acks.popleft() for _ in range(min(len(self._acks), _ACKS_PER_ROUND))]
        try:
            await asyncio.gather(*(client.publish(self.topics.ack, p, qos=1) for p in batch))
        except BaseException:
            self._acks.extendleft(reversed(batch))  # sent again after reconnecting
            raise
        self._acks_published += len(batch)
        if self._acks:
            self._wake.set()  # more after the telemetry


def _first_error(exc: BaseException) -> str:
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"[:300]


def tls_parameters(settings: MqttSettings) -> aiomqtt.TLSParameters | None:
    """The broker connection's TLS from ``[mqtt]`` (None without TLS): one place for every
    client of the bus (the companion, ``fleet command``, ``fleet view``)."""
    if not settings.tls:
        return None
    return aiomqtt.TLSParameters(
        ca_certs=str(settings.ca_file) if settings.ca_file else None,
        certfile=str(settings.cert_file) if settings.cert_file else None,
        keyfile=str(settings.key_file) if settings.key_file else None,
    )
