"""MAVLink 2 signing as PX4 applies it: one key per vehicle, every link, an unsigned allow-list.

With a key set, everything sent is signed (PX4 sets MAVLINK_SIGNING_FLAG_SIGN_OUTGOING on every
link, and MAVLink's C library then signs every MAVLink 2 frame, HEARTBEAT included) and everything
received must carry a valid signature, except the messages of the allow-list (PX4's
``mavlink_sign_control.cpp``: RADIO_STATUS, ADSB_VEHICLE, COLLISION; *not* HEARTBEAT), so that
radios and traffic receivers keep working. SETUP_SIGNING may install, change or (all-zero
key) remove the key: unsigned only while no key is set, never while armed. pymavlink does the
cryptography; this module holds the policy.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink

from companion.link import signature

PX4_UNSIGNED_ALLOWED = ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")
"""Messages PX4 accepts unsigned on a signed link (``unsigned_messages[]`` in PX4's
``src/modules/mavlink/mavlink_sign_control.cpp``; HEARTBEAT is not among them)."""

_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink's signing epoch


def message_ids(names: Iterable[str]) -> frozenset[int]:
    """MAVLink ids of message names (``HEARTBEAT`` ...); raises KeyError for unknown names."""
    out = set()
    for name in names:
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}", None)
        if msg_id is None:
            raise KeyError(name)
        out.add(msg_id)
    return frozenset(out)


def signing_timestamp(unix_s: float | None = None) -> int:
    """A signing timestamp (10 µs units since 2015) for ``unix_s`` (default: now)."""
    now = time.time() if unix_s is None else unix_s
    return max(0, int((now - _SIGNING_EPOCH_UNIX_S) * 100_000))


def parse_key(text: str) -> bytes:
    """A 32-byte key from 64 hex digits (whitespace ignored); raises ValueError otherwise."""
    digits = "".join(text.split())
    if len(digits) != 64:
        raise ValueError(f"a signing key is 64 hex digits (32 bytes), got {len(digits)} characters")
    return bytes.fromhex(digits)


def apply_key(mav: mavlink.MAVLink, key: bytes | None, allowed_ids: frozenset[int]) -> None:
    """Install ``key`` (None: signing off) on one pymavlink link object."""
    signing = mav.signing
    if key is None:
        signing.secret_key = None
        signing.sign_outgoing = False
        signing.allow_unsigned_callback = None
        return
    signature.install(mav)  # pymavlink's own check lets a forged frame block the link
    signing.secret_key = bytes(key)
    signing.sign_outgoing = True
    signing.timestamp = max(signing.timestamp, signing_timestamp())
    signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed_ids


def setup_signing_refusal(current_key: bytes | None, signed: bool, armed: bool) -> str | None:
    """Why a SETUP_SIGNING must be refused, or None when it may be applied."""
    if armed:
        return "signing setup refused while armed"
    if current_key is not None and not signed:
        return "signing setup refused: unsigned request while a key is set"
    return None
