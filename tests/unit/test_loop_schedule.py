"""The real-time tick window (companion/loop.py ``await_tick``) and the companions' niceness.

``await_tick`` is driven by a stand-in autopilot that publishes states on the event loop at
chosen instants; asserts are on which state a tick used and whether it locked, never on speed.
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import time

import numpy as np

from companion.link.telemetry import OwnState
from companion.loop import await_tick
from sitl_bridge.fleet.sitl.processes import _renice

DT = 0.05  # wide windows: the asserts must hold on a loaded box


class StreamStandIn:
    """``next_state`` / ``state`` with the semantics of ``MavlinkVehicle``'s."""

    def __init__(self) -> None:
        self.state: OwnState | None = None
        self._changed = asyncio.Event()

    def publish(self, boot_ms: int) -> None:
        zero = np.zeros(3)
        self.state = OwnState(boot_ms, zero, zero, 0.0, 0.0, time.monotonic())
        self._changed.set()
        self._changed = asyncio.Event()

    async def next_state(self, after_ms: int, timeout: float) -> OwnState | None:
        try:
            async with asyncio.timeout(timeout):
                while self.state is None or self.state.time_boot_ms <= after_ms:
                    await self._changed.wait()
                return self.state
        except TimeoutError:
            return None


def _run(coro):
    return asyncio.run(coro)


def test_a_state_inside_the_window_locks_the_tick_onto_it():
    async def scenario():
        ap = StreamStandIn()
        ap.publish(100)
        due = time.monotonic() + DT
        loop = asyncio.get_running_loop()
        loop.call_later(DT, ap.publish, 200)  # arrives at the window's centre
        return await await_tick(ap, due, DT, last_ms=100)

    own, _late, locked = _run(scenario())
    # No bound on when it returned (a loaded box can delay any wake-up): the tick locked onto
    # the state that arrived in the window instead of running on the stale one.
    assert locked and own.time_boot_ms == 200


def test_a_state_that_arrived_early_waits_for_the_window_to_open():
    async def scenario():
        ap = StreamStandIn()
        ap.publish(100)
        ap.publish(200)  # already there
        due = time.monotonic() + DT
        own, _late, locked = await await_tick(ap, due, DT, last_ms=100)
        return own, locked, time.monotonic() - (due - 0.5 * DT)

    own, locked, after_open = _run(scenario())
    assert locked and own.time_boot_ms == 200
    assert after_open >= 0.0  # never before the window opens: the period is kept


def test_no_new_state_runs_the_tick_at_the_window_end_on_the_last_one():
    async def scenario():
        ap = StreamStandIn()
        ap.publish(100)
        due = time.monotonic() + DT
        own, _late, locked = await await_tick(ap, due, DT, last_ms=100)
        return own, locked, time.monotonic() - (due + 0.5 * DT)

    own, locked, after_close = _run(scenario())
    assert not locked and own.time_boot_ms == 100  # stale: the watchdog sees its age
    assert after_close >= 0.0


def test_a_late_call_reports_how_late_the_tick_started():
    async def scenario():
        ap = StreamStandIn()
        ap.publish(100)
        due = time.monotonic() - 3 * DT  # the loop was starved for three periods
        return await await_tick(ap, due, DT, last_ms=100)

    _own, late, locked = _run(scenario())
    assert not locked and late >= 2.5 * DT


def test_renice_makes_a_child_nicer_than_its_parent():
    child = subprocess.Popen(["sleep", "30"])
    try:
        _renice(child.pid, 5)
        assert os.getpriority(os.PRIO_PROCESS, child.pid) == min(
            19, os.getpriority(os.PRIO_PROCESS, 0) + 5
        )
    finally:
        child.kill()
        child.wait()


def test_renice_of_a_process_already_gone_is_harmless():
    child = subprocess.Popen(["true"])
    child.wait()
    _renice(child.pid, 5)  # reaped: ProcessLookupError is swallowed
