"""The real-time clock: one bridge tick per 1/realtime_rate_hz of wall time.

Ticks are scheduled on the event loop's monotonic clock. A late tick is caught up (physics and
commander run for every missed tick, telemetry goes out once, at the last); more than
:data:`MAX_CATCH_UP` ticks behind, the backlog is dropped and counted, so simulated time then
runs slower than the wall clock instead of bursting. Before every tick, caught up or not, the
sockets are drained (``drain``), so each tick acts on the newest setpoint that has arrived, as a
real PX4's receiver thread would (see :mod:`.udp` for what reading one datagram per event-loop
iteration did under load).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

from sitl_bridge.bridge.core import Bridge

MAX_CATCH_UP = 5
"""Ticks run back to back when late; beyond this the rest are skipped."""


@dataclass
class RealtimeStats:
    """How well the wall clock was kept."""

    late_ticks: int = 0
    """Ticks that ran after their due time (caught up)."""
    dropped_ticks: int = 0
    """Ticks skipped because the bridge was too far behind."""


async def run_realtime(
    bridge: Bridge,
    stop: asyncio.Event,
    until_us: int | None,
    stats: RealtimeStats,
    drain: Callable[[], None] | None = None,
) -> None:
    loop = asyncio.get_running_loop()
    dt = bridge.dt
    start = loop.time()
    done = 0
    bridge.emit()
    while not stop.is_set() and (until_us is None or bridge.now_us < until_us):
        delay = start + (done + 1) * dt - loop.time()
        await asyncio.sleep(delay if delay > 0 else 0)
        due = int((loop.time() - start) / dt) - done
        if due <= 0:
            continue
        if due > 1:
            stats.late_ticks += due - 1
        if due > MAX_CATCH_UP:
            skipped = due - MAX_CATCH_UP
            stats.dropped_ticks += skipped
            start += skipped * dt
            due = MAX_CATCH_UP
        for k in range(due):
            if drain is not None:
                drain()
            bridge.step(emit=k == due - 1)
            done += 1
            if until_us is not None and bridge.now_us >= until_us:
                break
