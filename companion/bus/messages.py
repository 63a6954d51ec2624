"""The operator bus's wire formats: topics, commands and acks, telemetry and status (all JSON).

Everything arriving from the broker is untrusted: :func:`parse_command` accepts exactly the
documented shape (docs/operator-bus.md) and otherwise raises :class:`CommandError` with one line
for the error ack. Everything going out is made strict JSON: NaN and infinities become ``null``
(``json`` would otherwise emit the non-standard ``NaN``), numpy values become plain numbers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

MAX_COMMAND_BYTES = 4096
"""Command payloads above this are refused unread (an operator command is tens of bytes)."""
MAX_TELEMETRY_BYTES = 65536
MAX_ID_CHARS = 64
MAX_LIFETIME_S = 300.0
"""Longest lifetime a command may ask for (a command is for now, not for later)."""
SIG_CHARS = 64
"""A signature is HMAC-SHA256 in lowercase hex (docs/operator-bus.md, "Signed commands")."""
_MAX_DEPTH = 4
_COMMON_KEYS = frozenset({"id", "command", "sent_unix", "lifetime_s", "sig"})


@dataclass(frozen=True)
class Topics:
    """Topic names of one vehicle (fleet names and ids are validated topic-safe by the loader)."""

    fleet: str
    """Fleet name."""
    vehicle: str
    """Vehicle id."""

    @property
    def telemetry(self) -> str:
        return f"quadfleet/{self.fleet}/{self.vehicle}/telemetry"

    @property
    def status(self) -> str:
        return f"quadfleet/{self.fleet}/{self.vehicle}/status"

    @property
    def ack(self) -> str:
        return f"quadfleet/{self.fleet}/{self.vehicle}/ack"

    @property
    def command(self) -> str:
        return f"quadfleet/{self.fleet}/{self.vehicle}/command"

    @property
    def fleet_command(self) -> str:
        return f"quadfleet/{self.fleet}/command"


class CommandKind(StrEnum):
    START = "start"
    """Start (or restart) the mission: arm, offboard, fly."""
    HOLD = "hold"
    """Hold position where the vehicle is."""
    LAND = "land"
    """Land in place."""
    FORMATION = "formation"
    """Switch the leaders to the named formation of the fleet file."""


@dataclass(frozen=True)
class Command:
    """A validated operator command."""

    kind: CommandKind
    """What to do."""
    id: str | int | None
    """The operator's request id, echoed in the ack (None if not given)."""
    formation: str | None
    """Formation name (only for ``formation``; one of the fleet file's formations)."""
    fleet_wide: bool
    """True when it came on the fleet topic (every vehicle received it)."""
    received_unix: float
    """Wall-clock time of arrival, s since the epoch."""
    at_unix: float | None = None
    """``start`` only: wall-clock instant of mission time 0 (clocks synced by NTP/GPS)."""
    at_s: float | None = None
    """``formation`` only: mission time at which the switch begins (None = now)."""
    sent_unix: float | None = None
    """Fleet-time stamp: wall-clock instant the operator issued it (None = unstamped)."""
    lifetime_s: float | None = None
    """How long after ``sent_unix`` it may still act (None = the ``[mqtt]`` default)."""
    sig: bytes | None = field(default=None, repr=False)
    """HMAC-SHA256 tag the operator attached (None = unsigned)."""
    canonical: bytes = field(default=b"", repr=False)
    """The signed form: every key but ``sig``, as :func:`canonical_body` encodes them."""


class CommandError(ValueError):
    """A refused command; ``id`` and ``command`` are echoed in the error ack when readable."""

    def __init__(self, message: str, id: str | int | None = None, command: str | None = None):
        super().__init__(message)
        self.id = id
        self.command = command


def parse_command(
    payload: bytes | str,
    *,
    formations: Collection[str] = (),
    fleet_wide: bool = False,
    received_unix: float = 0.0,
) -> Command:
    """Payload -> :class:`Command`, or :class:`CommandError` saying in one line what is wrong.

    Pure (no clock, no I/O): only the shape is checked here; freshness, replays and the
    signature are the bus's :class:`companion.bus.gate.CommandGate`'s business."""
    data = _json_object(payload)
    kind, cid, echo = _kind(data)
    allowed = _COMMON_KEYS | {
        CommandKind.FORMATION: {"formation", "at_s"},
        CommandKind.START: {"at_unix"},
    }.get(kind, set())
    extra = sorted(set(data) - allowed)
    if extra:
        raise CommandError(f"unknown key {extra[0][:32]!r} for {kind.value}", cid, echo)
    formation = None
    if kind is CommandKind.FORMATION:
        formation = data.get("formation")
        if not isinstance(formation, str):
            raise CommandError(
                f"formation: expected a formation name, got {_json_kind(formation)}", cid, echo
            )
        if formation not in formations:
            known = ", ".join(formations)
            raise CommandError(f"formation: unknown {formation[:32]!r} ({known})", cid, echo)
    at_unix = _optional_time(
        data, "at_unix", cid, echo, lo=received_unix - 60.0, hi=received_unix + 86_400.0
    )
    at_s = _optional_time(data, "at_s", cid, echo, lo=0.0, hi=1e7)
    sent_unix = _optional_time(data, "sent_unix", cid, echo, lo=0.0, hi=1e11)
    lifetime_s = _optional_time(data, "lifetime_s", cid, echo, lo=0.0, hi=MAX_LIFETIME_S)
    if lifetime_s is not None and lifetime_s <= 0.0:
        raise CommandError(f"lifetime_s: must be > 0, got {lifetime_s:g}", cid, echo)
    sig = _signature(data, cid, echo)
    canonical = canonical_body({k: v for k, v in data.items() if k != "sig"})
    return Command(
        kind, cid, formation, fleet_wide, received_unix, at_unix, at_s,
        sent_unix, lifetime_s, sig, canonical,
    )  # fmt: skip


def _kind(data: dict[str, Any]) -> tuple[CommandKind, str | int | None, str | None]:
    """The command's kind, id and the name to echo in an error ack."""
    cid = data.get("id")
    if "id" in data and not _valid_id(cid):
        raise CommandError(
            f"id: expected a string of 1-{MAX_ID_CHARS} characters or an integer", None
        )
    name = data.get("command")
    echo = name if isinstance(name, str) and len(name) <= 32 else None
    if "command" not in data:
        raise CommandError("command: missing", cid)
    if not isinstance(name, str):
        raise CommandError(f"command: expected a string, got {_json_kind(name)}", cid)
    try:
        return CommandKind(name), cid, echo
    except ValueError:
        known = ", ".join(k.value for k in CommandKind)
        raise CommandError(f"command: unknown {name[:32]!r} ({known})", cid, echo) from None


def canonical_body(body: Mapping[str, Any]) -> bytes:
    """The one byte string a command's signature covers: its keys but ``sig``, sorted, as
    compact ASCII JSON (numbers as Python writes the parsed values: ints as ints, floats in
    their shortest round-trip form), so that signer and verifier agree on what they hash."""
    return json.dumps(
        body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    ).encode("ascii")


def _json_object(payload: bytes | str) -> dict[str, Any]:
    if isinstance(payload, str):
        payload = payload.encode("utf-8", "surrogatepass")
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandError(f"oversize: {len(payload)} bytes (limit {MAX_COMMAND_BYTES})")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError:
        raise CommandError("not UTF-8 text") from None
    try:
        data = json.loads(text, parse_constant=_no_constant, object_pairs_hook=_no_duplicates)
    except RecursionError:
        raise CommandError("not JSON: nested too deeply") from None
    except ValueError as exc:
        raise CommandError(f"not JSON: {_one_line(exc)}") from None
    if not isinstance(data, dict):
        raise CommandError(f"expected a JSON object, got {_json_kind(data)}")
    return data


def _signature(data, cid, echo) -> bytes | None:
    if "sig" not in data:
        return None
    value = data["sig"]
    if (
        not isinstance(value, str)
        or len(value) != SIG_CHARS
        or value.strip("0123456789abcdef") != ""
    ):
        raise CommandError(f"sig: expected {SIG_CHARS} lowercase hex digits", cid, echo)
    return bytes.fromhex(value)


def _optional_time(data, key, cid, echo, *, lo: float, hi: float) -> float | None:
    """A finite number within [lo, hi] (e.g. a start a day ahead at most, not in the past)."""
    if key not in data:
        return None
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not _finite(value):
        raise CommandError(
            f"{key}: expected a number of seconds, got {_json_kind(value)}", cid, echo
        )
    if not lo <= float(value) <= hi:
        raise CommandError(f"{key}: {value} is out of range [{lo:.0f}, {hi:.0f}]", cid, echo)
    return float(value)


def _finite(value: int | float) -> bool:
    """math.isfinite without its OverflowError on JSON integers beyond a float (fuzz)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def ack_payload(
    vehicle: str,
    id: str | int | None,
    command: str | None,
    ok: bool,
    error: str | None = None,
) -> bytes:
    """``{"vehicle", "id", "command", "ok", "error"}``; ``error`` is null when ok."""
    body = {
        "vehicle": vehicle,
        "id": id,
        "command": command,
        "ok": ok,
        "error": None if ok else _one_line(error or "refused"),
    }
    return json.dumps(body, separators=(",", ":")).encode()


# -- telemetry -------------------------------------------------------------------------------


class TelemetryError(ValueError):
    """Telemetry that does not fit the schema (a programming error in the caller)."""


_NUMBER, _STRING, _VEC3, _VEC4, _STRINGS, _OBJECT = range(6)
TELEMETRY_SCHEMA: Mapping[str, int] = {
    "t": _NUMBER,  # mission time, s (required)
    "mode": _STRING,  # state-machine mode (required)
    "position": _VEC3,  # world ENU, m
    "velocity": _VEC3,  # world ENU, m/s
    "yaw": _NUMBER,  # rad
    "yaw_rate": _NUMBER,  # rad/s
    "desired": _VEC4,  # desired [x, y, z, yaw]
    "error": _VEC4,  # tracking / containment error
    "sigma": _VEC4,  # sliding variable
    "gains": _VEC4,  # adaptive gains K
    "command": _VEC4,  # [ax, ay, az, yaw''] commanded
    "degradation": _STRING,  # nominal | hold | land
    "errors": _STRINGS,  # active problems, one line each
    "link": _OBJECT,  # autopilot link health (free-form, JSON scalars/lists/objects)
    "mesh": _OBJECT,  # mesh health (alive / lost / drops / latency / per-peer counts)
    "wind": _OBJECT,  # the autopilot's wind estimate (WIND_COV), ENU; absent: no estimate
    "loop": _OBJECT,  # control-loop timing (deadline misses, latency)
    "bus": _OBJECT,  # operator commands: queued, pending, refused by reason
    "extra": _OBJECT,  # anything else
}
TELEMETRY_REQUIRED = ("t", "mode")


def telemetry_body(data: Mapping[str, Any]) -> dict[str, Any]:
    """Validate against :data:`TELEMETRY_SCHEMA` and make it strict-JSON-safe."""
    if not isinstance(data, Mapping):
        raise TelemetryError(f"telemetry: expected a mapping, got {type(data).__name__}")
    for key in TELEMETRY_REQUIRED:
        if key not in data:
            raise TelemetryError(f"telemetry.{key}: missing (required)")
    out: dict[str, Any] = {}
    for key, value in data.items():
        kind = TELEMETRY_SCHEMA.get(key)
        where = f"telemetry.{key}"
        if kind is None:
            raise TelemetryError(f"{where}: unknown key (put free-form data under 'extra')")
        if kind == _NUMBER:
            out[key] = _number(value, where)
        elif kind == _STRING:
            if not isinstance(value, str):
                raise TelemetryError(f"{where}: expected a string, got {type(value).__name__}")
            out[key] = value
        elif kind in (_VEC3, _VEC4):
            out[key] = _vector(value, 3 if kind == _VEC3 else 4, where)
        elif kind == _STRINGS:
            if not isinstance(value, list | tuple) or not all(isinstance(s, str) for s in value):
                raise TelemetryError(f"{where}: expected a list of strings")
            out[key] = [_one_line(s) for s in value]
        else:
            if not isinstance(value, Mapping):
                raise TelemetryError(f"{where}: expected an object, got {type(value).__name__}")
            out[key] = json_safe(value, where, 1)
    return out


def dumps(body: Mapping[str, Any]) -> bytes:
    """Strict JSON (no NaN tokens), compact."""
    return json.dumps(body, allow_nan=False, separators=(",", ":")).encode()


def _number(value: Any, where: str) -> float | int | None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TelemetryError(f"{where}: expected a number, got {type(value).__name__}")
    if isinstance(value, int | np.integer):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


def _vector(value: Any, n: int, where: str) -> list[float | None]:
    if isinstance(value, np.ndarray):
        value = value.reshape(-1).tolist()
    if not isinstance(value, list | tuple) or len(value) != n:
        raise TelemetryError(f"{where}: expected {n} numbers")
    out = []
    for k, v in enumerate(value):
        x = _number(v, f"{where}[{k}]")
        out.append(None if x is None else float(x))
    return out


def json_safe(value: Any, where: str, depth: int = 1) -> Any:
    """Plain JSON data (NaN/inf -> null, numpy -> Python) or :class:`TelemetryError`."""
    if depth > _MAX_DEPTH:
        raise TelemetryError(f"{where}: nested deeper than {_MAX_DEPTH}")
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | float | np.integer | np.floating):
        return _number(value, where)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list | tuple):
        return [json_safe(v, f"{where}[{k}]", depth + 1) for k, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TelemetryError(f"{where}: keys must be strings, got {type(k).__name__}")
            out[k] = json_safe(v, f"{where}.{k}", depth + 1)
        return out
    raise TelemetryError(f"{where}: {type(value).__name__} is not JSON data")


# -- helpers ---------------------------------------------------------------------------------


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key[:32]!r}")
        out[key] = value
    return out


def _valid_id(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return abs(value) < 2**53
    return isinstance(value, str) and 0 < len(value) <= MAX_ID_CHARS and value.isprintable()


def _json_kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    return "an object"


def _one_line(text: object) -> str:
    return " ".join(str(text).split())[:300]


def exit_summary(stats) -> tuple[str, bool] | None:
    """``operator bus at exit: received N, refused: reason n, ...`` and whether anything was
    refused; None when no command came. A flood is read here, not one log line per command."""
    got = stats.commands_delivered + stats.commands_rejected - stats.refused.get("overflow", 0)
    if not got and not stats.refused:
        return None
    refused = ", ".join(f"{k} {v}" for k, v in sorted(stats.refused.items())) or "none"
    return f"operator bus at exit: received {got}, refused: {refused}", bool(stats.refused)
