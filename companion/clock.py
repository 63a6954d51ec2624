"""Mission time: the one clock every vehicle of a fleet must agree on.

The mission (virtual leader, formations) is a function of mission time, and it is never sent
over the radio: each companion evaluates it locally, so all of them must read the same clock.

- In SITL (``--lockstep`` or the realtime bridge) the autopilots share the bridge's clock, so
  mission time is autopilot time minus ``start_at_s`` — identical on every vehicle to the tick.
- On real drones each PX4 boots at its own moment: the fleet starts from an operator ``start``
  command carrying a wall-clock instant (``at_unix``), and mission time is NTP/GPS-synced wall
  time since then.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass


@dataclass
class MissionClock:
    """Converts the autopilot's ``time_boot_ms`` (or wall time) to mission seconds."""

    lockstep: bool
    """Simulated time: no extrapolation between ticks, ever."""
    start_at_autopilot_s: float | None = None
    """Mission 0 in autopilot seconds since boot (SITL, ``start = "autopilot_clock"``)."""
    start_at_unix: float | None = None
    """Mission 0 as wall-clock seconds (``start`` command with ``at_unix``)."""
    start_at_monotonic: float | None = None
    """Mission 0 as this process's monotonic time (``start = "immediate"`` or a bare command)."""

    @property
    def started(self) -> bool:
        return any(
            x is not None
            for x in (self.start_at_autopilot_s, self.start_at_unix, self.start_at_monotonic)
        )

    def autopilot_now_s(self, time_boot_ms: int, received_monotonic: float) -> float:
        """Autopilot time now; in real time, extrapolated from the last stamped message."""
        t = time_boot_ms / 1000.0
        if not self.lockstep:
            t += max(0.0, time.monotonic() - received_monotonic)
        return t

    def mission_time(self, time_boot_ms: int, received_monotonic: float) -> float | None:
        """Seconds since mission start (negative before it), or None if no start is set yet."""
        if self.start_at_autopilot_s is not None:
            return (
                self.autopilot_now_s(time_boot_ms, received_monotonic) - self.start_at_autopilot_s
            )
        if self.start_at_unix is not None:
            return time.time() - self.start_at_unix
        if self.start_at_monotonic is not None:
            return time.monotonic() - self.start_at_monotonic
        return None


class FleetClock:
    """Fleet time: Unix seconds every companion of a fleet reads alike, never an autopilot's
    boot clock (each PX4 boots at its own moment, seconds apart).

    Real time: the companion's own wall clock, which NTP/chrony/PTP or GPS keeps within
    milliseconds of its neighbours'. Lockstep: the autopilot's ``SYSTEM_TIME`` (GPS-style Unix
    time) mapped onto the tick's boot stamp, in whole microseconds, so every vehicle reads the
    same simulated instant exactly whatever its boot offset.
    """

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = lockstep
        self.unix_at_boot_us: int | None = None
        """Lockstep: Unix µs of this autopilot's boot-time zero (from SYSTEM_TIME)."""

    def learn(self, system_time) -> None:
        """Take the boot-to-Unix mapping from a SYSTEM_TIME (lockstep; first valid one)."""
        if self.unix_at_boot_us is not None or system_time is None:
            return
        unix_us = int(system_time.time_unix_usec)
        if unix_us > 0:
            self.unix_at_boot_us = unix_us - 1000 * int(system_time.time_boot_ms)

    @property
    def ready(self) -> bool:
        return not self.lockstep or self.unix_at_boot_us is not None

    def now_us(self, time_boot_ms: int) -> int:
        """Fleet time (µs) of the tick stamped ``time_boot_ms`` (lockstep) or of now."""
        if not self.lockstep:
            return time.time_ns() // 1000
        if self.unix_at_boot_us is None:
            raise RuntimeError("fleet time unknown: no SYSTEM_TIME from the autopilot yet")
        return 1000 * int(time_boot_ms) + self.unix_at_boot_us

    def boot_s(self, fleet_us: int) -> float:
        """Lockstep: this autopilot's boot time (s) of fleet instant ``fleet_us``."""
        return (fleet_us - (self.unix_at_boot_us or 0)) // 1000 / 1000.0


class Pacer:
    """How the flight sequence waits between its checks, and how its timeouts count.

    Lockstep: one answered control tick per wait (the control loop calls :meth:`ticked` right
    after sending each answer), and timeouts count simulated seconds — so every command the
    sequence sends leaves between the same two ticks in every run, which is what makes a
    lockstep fleet deterministic. A wall-clock bound still ends a wait if the simulation
    stalls. Realtime: a short sleep, timeouts in wall seconds.
    """

    def __init__(self, lockstep: bool, poll_s: float = 0.02, stall_factor: float = 20.0) -> None:
        self.lockstep = lockstep
        self.poll_s = poll_s
        self.stall_factor = stall_factor
        self._tick = asyncio.Event()
        self._sim_now = 0.0

    def ticked(self, autopilot_s: float) -> None:
        self._sim_now = autopilot_s
        self._tick.set()

    def now(self) -> float:
        return self._sim_now if self.lockstep else time.monotonic()

    async def pause(self) -> None:
        if not self.lockstep:
            await asyncio.sleep(self.poll_s)
            return
        self._tick.clear()
        # If the simulation stalls, deadlines fall back to their wall-clock bound.
        # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a cancellation that
        # arrives as the tick is set, and a cancelled flight then never ends (fleet sitl's
        # Ctrl-C hung on it about one run in two).
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(1.0):
                await self._tick.wait()

    def deadline(self, timeout_s: float) -> tuple[float, float]:
        """(deadline on :meth:`now`, wall-clock bound)."""
        wall = time.monotonic() + (
            timeout_s * self.stall_factor + 30.0 if self.lockstep else timeout_s
        )
        return self.now() + timeout_s, wall

    def expired(self, deadline: tuple[float, float]) -> bool:
        return self.now() >= deadline[0] or time.monotonic() >= deadline[1]
