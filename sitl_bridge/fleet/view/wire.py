"""Reading the fleet's MQTT messages in the view: every payload is hostile until checked.

:func:`parse_telemetry`, :func:`parse_status` and :func:`parse_ack` take raw bytes and return a
plain dict of the fields the view draws, or raise :class:`WireError` with one line saying what
is wrong. Nothing here trusts a type, a size or a number's finiteness; a malformed message is
counted and shown by the caller, never drawn.
"""

from __future__ import annotations

import json
import math
from typing import Any

from companion.bus.messages import MAX_TELEMETRY_BYTES

_MAX_TEXT = 300
_MAX_LIST = 64


class WireError(ValueError):
    """A payload the view refuses (one line)."""


def split_topic(topic: str, fleet: str) -> tuple[str, str] | None:
    """``quadfleet/<fleet>/<vehicle>/<kind>`` -> (vehicle, kind), else None."""
    parts = topic.split("/")
    if len(parts) != 4 or parts[0] != "quadfleet" or parts[1] != fleet:
        return None
    return parts[2], parts[3]


def _object(payload: bytes) -> dict[str, Any]:
    if len(payload) > MAX_TELEMETRY_BYTES:
        raise WireError(f"oversize: {len(payload)} bytes (limit {MAX_TELEMETRY_BYTES})")
    try:
        body = json.loads(bytes(payload).decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise WireError("not UTF-8 text") from None
    except RecursionError:
        raise WireError("not JSON: nested too deeply") from None
    except ValueError as exc:
        raise WireError(f"not JSON: {_line(exc)}") from None
    if not isinstance(body, dict):
        raise WireError(f"expected a JSON object, got {type(body).__name__}")
    return body


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _number(body: dict, key: str, *, required: bool = False) -> float | None:
    value = body.get(key)
    if value is None:
        if required:
            raise WireError(f"{key}: missing")
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError(f"{key}: expected a number, got {type(value).__name__}")
    try:
        value = float(value)
    except OverflowError:
        raise WireError(f"{key}: out of range") from None
    if not math.isfinite(value):
        if required:
            raise WireError(f"{key}: not finite")
        return None
    return value


def _vector(body: dict, key: str, n: int) -> list[float | None] | None:
    value = body.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != n:
        raise WireError(f"{key}: expected {n} numbers")
    return [_number({"v": v}, "v") if v is not None else None for v in value]


def _text(body: dict, key: str, default: str | None = None) -> str | None:
    value = body.get(key, default)
    if value is None or isinstance(value, str):
        return None if value is None else _line(value)
    raise WireError(f"{key}: expected a string, got {type(value).__name__}")


def _line(value: object) -> str:
    return " ".join(str(value).split())[:_MAX_TEXT]


def _strings(value: Any) -> list[str]:
    if not isinstance(value, list):
        return []
    return [_line(v) for v in value[:_MAX_LIST] if isinstance(v, str)]


def parse_telemetry(payload: bytes) -> dict[str, Any]:
    """The telemetry fields the view uses (docs/operator-bus.md "Telemetry")."""
    body = _object(payload)
    out: dict[str, Any] = {
        "t": _number(body, "t", required=True),
        "mode": _text(body, "mode") or "?",
        "seq": _number(body, "seq"),
        "wall_time": _number(body, "wall_time"),
        "degradation": _text(body, "degradation"),
        "errors": _strings(body.get("errors")),
    }
    for key, n in (("position", 3), ("velocity", 3), ("desired", 4), ("error", 4), ("gains", 4)):
        out[key] = _vector(body, key, n)
    out["link"] = _link(body.get("link"))
    out["mesh"] = _mesh(body.get("mesh"))
    out["wind"] = _wind(body.get("wind"))
    extra = body.get("extra") if isinstance(body.get("extra"), dict) else {}
    out["safety_interventions"] = _number(extra, "safety_interventions")
    return out


def _link(link: Any) -> dict[str, Any]:
    if not isinstance(link, dict):
        return {}
    mode = link.get("autopilot_mode")
    armed = link.get("armed")
    return {
        "autopilot_mode": _line(mode) if isinstance(mode, str) else None,
        "armed": armed if isinstance(armed, bool) else None,
        "received": _safe_number(link, "received"),
        "bad": _safe_number(link, "bad"),
        "latency_p99_ms": _safe_number(link, "latency_p99_ms"),
        "deadline_misses": _safe_number(link, "deadline_misses"),
    }


def _mesh(mesh: Any) -> dict[str, Any]:
    if not isinstance(mesh, dict):
        return {}
    out: dict[str, Any] = {"lost": _strings(mesh.get("lost"))}
    for key in ("ages", "loss"):
        table = mesh.get(key)
        if isinstance(table, dict):
            out[key] = {
                _line(k)[:64]: v
                for k, v in list(table.items())[:_MAX_LIST]
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            }
    peers = mesh.get("peers")
    if isinstance(peers, dict):
        out["peers"] = {
            k: v
            for k, v in list(peers.items())[:_MAX_LIST]
            if len(k) <= 64 and k.isprintable() and _counts(v)
        }
    dropped = mesh.get("dropped")
    if isinstance(dropped, dict):
        out["dropped"] = sum(
            v for v in dropped.values() if isinstance(v, int) and not isinstance(v, bool)
        )
    return out


def _counts(value: Any) -> bool:
    """``[received, expected]``: two integers, 0 <= received <= expected < 2**53."""
    if type(value) is not list or len(value) != 2:
        return False
    r, e = value
    return type(r) is int and type(e) is int and 0 <= r <= e < 2**53


def _wind(wind: Any) -> dict[str, Any] | None:
    """The autopilot's wind estimate (ENU m/s), drawn: absent or null is "no estimate", a
    malformed one refuses the message."""
    if wind is None:
        return None
    if not isinstance(wind, dict):
        raise WireError(f"wind: expected an object, got {type(wind).__name__}")
    try:
        velocity = _vector(wind, "velocity", 3)
    except WireError as exc:
        raise WireError(f"wind.{exc}") from None
    if velocity is None or None in velocity:
        return None
    age, behind = _number(wind, "age_s"), _number(wind, "behind_s")
    return {
        "velocity": velocity,
        "age_s": None if age is None else max(0.0, age),
        "behind_s": None if behind is None else max(0.0, behind),
    }


def _safe_number(body: dict, key: str) -> float | None:
    try:
        return _number(body, key)
    except WireError:
        return None


def parse_status(payload: bytes) -> dict[str, Any]:
    """The retained status: ``online`` / ``offline`` (the last will says ``clean: false``)."""
    body = _object(payload)
    status = _text(body, "status")
    if status not in ("online", "offline"):
        raise WireError(f"status: expected 'online' or 'offline', got {status!r}")
    clean = body.get("clean")
    return {
        "status": status,
        "mode": _text(body, "mode"),
        "clean": clean if isinstance(clean, bool) else None,
        "wall_time": _number(body, "wall_time"),
    }


def parse_ack(payload: bytes) -> dict[str, Any]:
    """A vehicle's answer to a command: ``{"vehicle", "id", "command", "ok", "error"}``."""
    body = _object(payload)
    ok = body.get("ok")
    if not isinstance(ok, bool):
        raise WireError("ok: expected true or false")
    cid = body.get("id")
    if isinstance(cid, bool) or (cid is not None and not isinstance(cid, str | int)):
        raise WireError("id: expected a string or an integer")
    return {
        "id": None if cid is None else _line(cid)[:64],
        "command": _text(body, "command"),
        "ok": ok,
        "error": _text(body, "error"),
    }
