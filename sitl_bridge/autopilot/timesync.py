"""The autopilot's clocks as MAVLink shows them: boot time, wall-style time, TIMESYNC replies.

Boot time is the bridge's simulated time (``time_boot_ms``, ``time_usec`` and TIMESYNC's
nanoseconds all count from the bridge's start). ``SYSTEM_TIME.time_unix_usec`` is the wall clock
in real time and a fixed epoch plus simulated time in lockstep, so lockstep logs stay
reproducible (docs/lockstep.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

LOCKSTEP_EPOCH_UNIX_US = 1_767_225_600_000_000
"""2026-01-01T00:00:00Z: SYSTEM_TIME's origin in lockstep."""


@dataclass(frozen=True)
class TimeBase:
    """How boot time maps to Unix time."""

    unix_at_boot_us: int
    """Unix time (µs) that boot time 0 corresponds to."""

    @classmethod
    def wall(cls) -> TimeBase:
        return cls(int(time.time() * 1e6))

    @classmethod
    def lockstep(cls) -> TimeBase:
        return cls(LOCKSTEP_EPOCH_UNIX_US)

    def unix_usec(self, now_us: int) -> int:
        return self.unix_at_boot_us + now_us


def timesync_reply(msg, now_us: int):
    """The answer to a TIMESYNC request (tc1 = 0), or None for anything else.

    A request carries the sender's clock in ts1; the reply puts ours in tc1 and echoes ts1, which
    is how MAVSDK and MAVROS estimate the offset and the round trip.
    """
    if msg.tc1 != 0:
        return None
    return mavlink.MAVLink_timesync_message(now_us * 1000, msg.ts1)
