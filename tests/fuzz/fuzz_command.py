"""Fuzz the operator command parser (``companion.bus.messages.parse_command``): MQTT payload
bytes -> a validated command or a one-line :class:`CommandError`, and its error ack.

A bug is: any other exception; an error that is not one line; an ack that is not strict JSON;
a command outside the documented shape (unknown kind or formation, an id of the wrong type, a
start time out of its window, a non-finite time).
"""

from __future__ import annotations

import json
import math
import sys

import atheris

from tests.fuzz import runner

with atheris.instrument_imports(include=runner.INSTRUMENTED):
    from companion.bus.messages import (
        MAX_ID_CHARS,
        CommandError,
        CommandKind,
        ack_payload,
        parse_command,
    )

FORMATIONS = ("ring", "tetrahedron")
NOW = 1_800_000_000.0


def _check_ack(raw: bytes) -> None:
    body = json.loads(raw, parse_constant=lambda name: (_ for _ in ()).throw(ValueError(name)))
    assert set(body) == {"vehicle", "id", "command", "ok", "error"}, body


def _check_command(cmd) -> None:
    assert isinstance(cmd.kind, CommandKind)
    assert (
        cmd.id is None
        or (isinstance(cmd.id, int) and not isinstance(cmd.id, bool))
        or (isinstance(cmd.id, str) and 0 < len(cmd.id) <= MAX_ID_CHARS)
    ), cmd.id
    assert (cmd.formation is not None) == (cmd.kind is CommandKind.FORMATION), cmd
    assert cmd.formation is None or cmd.formation in FORMATIONS, cmd
    if cmd.at_unix is not None:
        assert cmd.kind is CommandKind.START and math.isfinite(cmd.at_unix), cmd
        assert NOW - 60.0 <= cmd.at_unix <= NOW + 86_400.0, cmd
    if cmd.at_s is not None:
        assert cmd.kind is CommandKind.FORMATION and math.isfinite(cmd.at_s), cmd


def one_input(data: bytes) -> None:
    fleet_wide = bool(data[:1]) and data[0] & 1 == 1
    try:
        cmd = parse_command(data, formations=FORMATIONS, fleet_wide=fleet_wide, received_unix=NOW)
    except CommandError as exc:
        message = str(exc)
        assert message and "\n" not in message, f"CommandError not one line: {message!r}"
        _check_ack(ack_payload("F1", exc.id, exc.command, False, message))
        return
    _check_command(cmd)
    _check_ack(ack_payload("F1", cmd.id, cmd.kind.value, True))


def seeds() -> dict[str, bytes]:
    """Commands as docs/operator-bus.md shows them, and near misses."""
    docs = {
        "land": {"command": "land", "id": "op-17"},
        "formation": {"command": "formation", "formation": "tetrahedron", "id": 42},
        "formation_at": {"command": "formation", "formation": "ring", "at_s": 12.5},
        "start": {"command": "start"},
        "start_at": {"command": "start", "at_unix": NOW + 30.0, "id": "go"},
        "hold": {"command": "hold", "id": 7},
        "unknown": {"command": "fly"},
    }
    out = {k: json.dumps(v).encode() for k, v in docs.items()}
    out["not_object"] = b'["land"]'
    out["nested"] = b'{"command": "land", "id": {"a": [1, 2, {"b": null}]}}'
    return out


if __name__ == "__main__":
    runner.main(one_input)
    sys.exit(0)
