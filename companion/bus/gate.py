"""Which well-formed operator commands may act: signed (when required), fresh, never replayed.

A command that parsed (:func:`companion.bus.messages.parse_command`) still has to pass, in
order: its signature when ``[mqtt] command_auth = "hmac"``, its fleet-time stamp (``sent_unix``,
wall-clock seconds: fleets keep their clocks in sync with NTP/chrony/GPS) against its lifetime
and the clock tolerance, and the replay cache, which remembers every admitted id until its
lifetime is over (after that the stamp alone refuses it). Refusals are :class:`CommandError`
with one line for the error ack and a reason counted in :attr:`CommandGate.refused`.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter, deque

from companion.bus.messages import Command, CommandError
from companion.bus.settings import CommandAuth, MqttSettings
from companion.bus.signing import verify

REPLAY_CACHE = 4096
"""Ids remembered at most; when all are still live, new commands are refused (fail closed)."""


class CommandGate:
    """Signature, freshness and replay checks of one vehicle's bus (state: the replay cache)."""

    def __init__(self, settings: MqttSettings, capacity: int = REPLAY_CACHE) -> None:
        self.settings = settings
        self.capacity = capacity
        self.refused: Counter[str] = Counter()
        """Refusals by reason: unsigned, bad_signature, unstamped, stale, future, replay,
        replay_cache_full."""
        self._seen: dict[str, float] = {}
        self._order: deque[tuple[float, str]] = deque()

    def admit(self, command: Command, topic: str, now: float) -> None:
        """Raise :class:`CommandError` unless ``command`` (received on ``topic`` at wall time
        ``now``) may act; remember its id when it may."""
        self._expire(now)
        expires = self._fresh_until(command, topic, now)
        key = _replay_key(command, topic)
        if key in self._seen:
            self._refuse("replay", command, f"replay: id {_shown(command)} was already received")
        if len(self._seen) >= self.capacity:
            self._refuse(
                "replay_cache_full",
                command,
                f"busy: {self.capacity} commands received within their lifetimes; try later",
            )
        self._seen[key] = expires
        self._order.append((expires, key))

    def _fresh_until(self, command: Command, topic: str, now: float) -> float:
        s = self.settings
        if s.command_auth is CommandAuth.HMAC:
            if command.sig is None:
                self._refuse(
                    "unsigned",
                    command,
                    'unsigned: this fleet requires signed commands ([mqtt] command_auth = "hmac")',
                )
            if not verify(s.command_key, topic, command):
                self._refuse(
                    "bad_signature",
                    command,
                    "bad signature: wrong key, altered, or signed for another topic",
                )
        lifetime = s.command_lifetime_s if command.lifetime_s is None else command.lifetime_s
        if command.sent_unix is None:
            if s.require_stamp:
                self._refuse(
                    "unstamped",
                    command,
                    "sent_unix: missing (this fleet requires stamped commands; "
                    "`fleet command` stamps them)",
                )
            return now + lifetime
        ahead = command.sent_unix - now
        if ahead > s.clock_tolerance_s:
            self._refuse(
                "future",
                command,
                f"stale: stamped {ahead:.1f} s in the future (clock tolerance "
                f"{s.clock_tolerance_s:g} s): check the clocks' sync",
            )
        if -ahead > lifetime:
            self._refuse(
                "stale", command, f"stale: sent {-ahead:.1f} s ago, lifetime {lifetime:g} s"
            )
        return command.sent_unix + lifetime

    def _expire(self, now: float) -> None:
        """Forget ids whose lifetime is over (oldest first; a full sweep when at capacity)."""
        while self._order and self._order[0][0] < now:
            _, key = self._order.popleft()
            if self._seen.get(key, now) < now:
                del self._seen[key]
        if len(self._seen) >= self.capacity:
            self._seen = {k: t for k, t in self._seen.items() if t >= now}
            self._order = deque((t, k) for t, k in self._order if k in self._seen)

    def _refuse(self, reason: str, command: Command, message: str) -> None:
        self.refused[reason] += 1
        raise CommandError(message, command.id, command.kind.value)

    def __len__(self) -> int:
        return len(self._seen)


def _replay_key(command: Command, topic: str) -> str:
    """The id (as JSON, so 1 and "1" differ); without an id, the body and topic's digest."""
    if command.id is not None:
        return "id:" + json.dumps(command.id)
    digest = hashlib.sha256(topic.encode() + b"\0" + command.canonical).hexdigest()
    return "body:" + digest


def _shown(command: Command) -> str:
    return "(none: same body)" if command.id is None else repr(command.id)[:70]
