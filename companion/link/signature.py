"""MAVLink 2 signature checks that a forged frame cannot poison (used by both link ends).

pymavlink's ``MAVLink.check_signature`` records a stream's timestamp *before* comparing the
signature, so one unsigned-by-us frame carrying a timestamp far ahead (no key needed) makes every
genuine frame of that (link id, system, component) stream "old" from then on: a one-datagram
denial of service of a signed link (found while fuzzing, docs/fuzzing.md). Here the signature
is verified first and only a genuine frame moves the stream's timestamp; the replay rules are
MAVLink's (strictly increasing per stream; a new stream at most one minute behind our clock).
"""

from __future__ import annotations

import functools
import hashlib
import hmac

NEW_STREAM_LAG = 6_000_000
"""A new stream's first timestamp may be this far behind ours (10 µs units: one minute)."""


def check_signature(mav, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """True if ``msgbuf`` (a whole signed frame) is signed with ``mav``'s key and not a replay."""
    signing = mav.signing
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    stream = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False
    if last is None and timestamp + NEW_STREAM_LAG < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def install(mav) -> None:
    """Make a pymavlink ``MAVLink`` object verify signatures with :func:`check_signature`."""
    mav.check_signature = functools.partial(check_signature, mav)
