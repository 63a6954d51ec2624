"""Signed operator commands: HMAC-SHA256 over a canonical encoding (docs/operator-bus.md).

The tag covers a domain string, the topic the command is published on and the command's
canonical body (:func:`companion.bus.messages.canonical_body`: every key but ``sig``). Binding
the topic means a command signed for F1 cannot be re-published to F2 or to the whole fleet;
the stamp and id inside the body are what the receiver's freshness and replay checks read.
Both sides use this module: the companion's bus to verify, ``fleet command`` to sign.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from typing import Any

from companion.bus.messages import Command, canonical_body

DOMAIN = b"quadfleet-command-v1"
"""Domain separation: no other quadfleet HMAC (mesh packets) hashes a message that starts so."""


def command_tag(key: bytes, topic: str, canonical: bytes) -> bytes:
    """HMAC-SHA256(key, DOMAIN || 0 || topic || 0 || canonical body)."""
    mac = hmac.new(key, digestmod=hashlib.sha256)
    mac.update(DOMAIN + b"\0" + topic.encode("utf-8") + b"\0")
    mac.update(canonical)
    return mac.digest()


def verify(key: bytes, topic: str, command: Command) -> bool:
    """True when ``command`` carries a tag made with ``key`` for this very topic and body."""
    if command.sig is None:
        return False
    return hmac.compare_digest(command_tag(key, topic, command.canonical), command.sig)


def build_command(
    kind: str,
    *,
    topic: str,
    id: str | int | None,
    sent_unix: float | None,
    lifetime_s: float | None,
    key: bytes | None = None,
    **fields: Any,
) -> bytes:
    """A command payload as an operator sends it: stamped, and signed when ``key`` is given.

    ``fields`` are the command's own keys (``formation``, ``at_s``, ``at_unix``); None values
    are left out."""
    body = {"command": kind, "id": id, "sent_unix": sent_unix, "lifetime_s": lifetime_s}
    body.update(fields)
    body = {k: v for k, v in body.items() if v is not None}
    if key is not None:
        body["sig"] = command_tag(key, topic, canonical_body(body)).hex()
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
