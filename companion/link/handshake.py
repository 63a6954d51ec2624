"""How long the companion keeps asking a slow autopilot, and how often.

A loaded PX4 confirms late: OFFBOARD showed in its HEARTBEAT about 3 s after the request with 8
instances on 2 cores, and parameter echoes went missing (px4-facts.md). A late confirmation is
not a refusal, so every handshake (mode change, arming, disarming, parameter write or read-back)
is re-sent with a growing wait until the autopilot confirms it or ``deadline_s`` has passed.
"""

from __future__ import annotations

import asyncio
import struct
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink


@dataclass(frozen=True)
class Backoff:
    """Retry schedule of one handshake (``[link]`` ``handshake_*`` settings)."""

    deadline_s: float = 15.0
    """Total time a handshake is retried before it counts as refused."""
    first_wait_s: float = 1.2
    """Wait for the confirmation after the first request (PX4's HEARTBEAT is 1 Hz)."""
    max_wait_s: float = 3.0
    """Longest wait between two requests; each wait is 1.5 times the one before."""

    def waits(self):
        """Endless waits: first_wait_s, then growing by 1.5 up to max_wait_s."""
        wait = self.first_wait_s
        while True:
            yield wait
            wait = min(wait * 1.5, self.max_wait_s)


def schedules(
    deadline_s: float, first_wait_s: float, max_wait_s: float, param_deadline_s: float
) -> tuple[Backoff, Backoff]:
    """Retry schedules of modes/arming and of parameters from ``[link]``'s handshake keys."""
    modes = Backoff(deadline_s, min(first_wait_s, max_wait_s), max_wait_s)
    params = Backoff(param_deadline_s, 1.0, max(1.0, max_wait_s))
    return modes, params


PARAM_BACKOFF = Backoff(deadline_s=15.0, first_wait_s=1.0, max_wait_s=3.0)
"""Parameter writes and read-backs before take-off: nothing is urgent then."""


async def param_exchange(queue: asyncio.Queue, request, wanted, backoff: Backoff, decode):
    """Call ``request()`` and wait for a PARAM_VALUE on ``queue``, re-sending with a growing
    wait; a late echo still counts (the queue stays open across re-sends). ``wanted`` None
    (a read): the first answer; otherwise the first echo equal to it. Returns the last value
    seen (None if none came). Wall-clock deadline: before the first lockstep answer simulated
    time stands still."""
    deadline = time.monotonic() + backoff.deadline_s
    seen = None
    for wait in backoff.waits():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return seen
        request()
        try:
            async with asyncio.timeout(min(wait, remaining)):
                while True:
                    seen = decode(await queue.get())
                    if wanted is None or same_value(seen, wanted):
                        return seen
        except TimeoutError:
            continue
    return seen  # pragma: no cover (waits() never ends)


def same_value(echoed: float | int, wanted: float | int) -> bool:
    """A parameter echo equals the value written (INT32 exactly, REAL32 to float precision)."""
    if isinstance(wanted, int):
        return echoed == wanted
    return abs(float(echoed) - wanted) <= 1e-6 * max(1.0, abs(wanted))


def decode_param(msg) -> float | int:
    """PARAM_VALUE's value: INT32 (and smaller) types travel byte-wise in the float."""
    if msg.param_type in (
        mavlink.MAV_PARAM_TYPE_INT32,
        mavlink.MAV_PARAM_TYPE_UINT32,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_UINT16,
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_UINT8,
    ):
        return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
    return float(msg.param_value)
