"""The ``sitl-bridge`` process: sockets up, clock running, clean shutdown on SIGINT/SIGTERM.

Everything runs in one asyncio loop: the UDP endpoints' callbacks, the clock driver that steps
the world, and a housekeeping task (flushes, stats, peer expiry). On a signal or at the end of
``--duration`` the sockets close, ``states.csv`` is flushed and ``bridge_stats.json`` written
with every vehicle's counters; a one-line summary goes to stderr.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from companion.config import FleetConfig, VehicleEntry
from companion.link.udp import DrainingEndpoint
from sitl_bridge.bridge.core import Bridge
from sitl_bridge.bridge.endpoints import VehicleEndpoints
from sitl_bridge.bridge.lockstep import LockstepGate, run_lockstep
from sitl_bridge.bridge.mission_clock import STDIN, follow_stdin
from sitl_bridge.bridge.realtime import RealtimeStats, run_realtime
from sitl_bridge.bridge.truth import TruthWriter
from sitl_bridge.config import ClockMode, SimulationConfig

log = logging.getLogger("sitl_bridge")
STATS_EVERY_S = 5.0
"""Wall-clock interval between rewrites of ``bridge_stats.json`` while running."""


@dataclass(frozen=True)
class RunSpec:
    """Everything one bridge run needs, resolved from the command line and the fleet file."""

    config: FleetConfig
    """The fleet."""
    sim: SimulationConfig
    """Its simulator sections."""
    served: tuple[VehicleEntry, ...]
    """Vehicles this process emulates, in config order."""
    endpoints: tuple[VehicleEndpoints, ...]
    """Their UDP endpoints, same order."""
    clock: ClockMode
    """Real time or lockstep."""
    out: Path | None
    """Run directory for ``states.csv`` and ``bridge_stats.json`` (None: record nothing)."""
    duration_s: float | None
    """Stop after this much simulated time (None: until a signal)."""
    mission_zero: float | str | None = None
    """Bridge time of mission time 0 (the wind's schedule counts from it); ``"stdin"``: the
    harness will say; None: what the fleet file says (:mod:`sitl_bridge.bridge.mission_clock`)."""


class StartError(RuntimeError):
    """The bridge could not start (a port in use, an unwritable directory): one line."""


def _stats(bridge: Bridge, spec: RunSpec, wall_s: float, cpu0: float, extra: dict) -> dict:
    return {
        "clock": spec.clock.value,
        "sim_time_s": round(bridge.now, 6),
        "wall_time_s": round(wall_s, 3),
        "ticks": bridge.ticks,
        "tick_s": bridge.dt,
        "cpu_s": round(time.process_time() - cpu0, 3),
        **extra,
        "vehicles": {
            v.setup.vehicle_id: {
                "sysid": v.sysid,
                "problems": v.counters.problems(),
                "counters": v.counter_values(),
            }
            for v in bridge.vehicles
        },
    }


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


async def _open_links(bridge: Bridge, spec: RunSpec) -> list[DrainingEndpoint]:
    opened = []
    try:
        for link, bind in bridge.make_links(spec.endpoints):
            try:
                transport = await DrainingEndpoint.open(link, bind)
            except OSError as exc:
                raise StartError(
                    f"cannot bind UDP {bind[0]}:{bind[1]} ({exc.strerror or exc}); "
                    "is another bridge or PX4 running?"
                ) from None
            opened.append(transport)
    except BaseException:
        for t in opened:
            t.close()
        raise
    return opened


async def serve(spec: RunSpec, ready=None) -> dict:
    """Run until a signal (or the duration); returns the final stats."""
    truth = _truth_writer(spec)
    bridge = Bridge(spec.config, spec.sim, spec.served, spec.clock, truth)
    transports = []
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    started = time.monotonic()
    cpu0 = time.process_time()
    rt_stats = RealtimeStats()
    gate: LockstepGate | None = None
    try:
        transports = await _open_links(bridge, spec)
        log.info("clock: bridge time 0 is Unix %.6f s", bridge.unix_at_boot_s)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if spec.clock is ClockMode.LOCKSTEP:
            s = spec.sim.sitl
            gate = LockstepGate(
                bridge, s.lockstep_timeout_s, s.lockstep_start_timeout_s, s.lockstep_resend_s
            )
        _start_mission_clock(bridge, spec)
        bridge.record_initial()
        if ready is not None:
            ready(bridge)
        until = None if spec.duration_s is None else round(spec.duration_s * 1e6)

        def drain() -> None:
            for t in transports:
                t.drain()

        def extra() -> dict:
            out = {"realtime": vars(rt_stats).copy()} if gate is None else {}
            if gate is not None:
                out["lockstep"] = gate.stats()
            return out

        async with asyncio.TaskGroup() as tasks:
            keeper = tasks.create_task(_housekeeping(bridge, spec, started, cpu0, extra))
            told = None
            if spec.mission_zero == STDIN:
                told = tasks.create_task(follow_stdin(bridge.set_mission_zero))
            if gate is not None:
                await run_lockstep(bridge, gate, stop, until)
            else:
                await run_realtime(bridge, stop, until, rt_stats, drain)
            keeper.cancel()
            if told is not None:
                told.cancel()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        for t in transports:
            t.close()
        if truth is not None:
            truth.close()
    return _final_stats(bridge, spec, time.monotonic() - started, cpu0, extra())


def _start_mission_clock(bridge: Bridge, spec: RunSpec) -> None:
    """Where the wind's schedule starts: told later on stdin, or known now (logged)."""
    if spec.mission_zero == STDIN:
        bridge.wait_for_mission_zero()
        return
    zero = bridge.mission_zero_s if spec.mission_zero is None else spec.mission_zero
    bridge.set_mission_zero(float(zero))  # type: ignore[arg-type]


def _truth_writer(spec: RunSpec) -> TruthWriter | None:
    """The ground-truth writer of ``--out`` (None without); a StartError if it cannot write."""
    if spec.out is None:
        return None
    try:
        spec.out.mkdir(parents=True, exist_ok=True)
        every = round(1e6 / spec.sim.sim.record_hz)
        return TruthWriter(spec.out / "states.csv", every)
    except OSError as exc:
        raise StartError(f"cannot write to {spec.out} ({exc.strerror or exc})") from None


async def _housekeeping(bridge: Bridge, spec: RunSpec, started: float, cpu0: float, extra) -> None:
    """Forget silent link peers and refresh ``bridge_stats.json`` every ``STATS_EVERY_S``."""
    while True:
        await asyncio.sleep(STATS_EVERY_S)
        for v in bridge.vehicles:
            for link in v.links:
                link.expire_peers()
        if spec.out is not None:
            wall = time.monotonic() - started
            _write_json(spec.out / "bridge_stats.json", _stats(bridge, spec, wall, cpu0, extra()))


def _final_stats(bridge: Bridge, spec: RunSpec, wall: float, cpu0: float, extra: dict) -> dict:
    """The last ``bridge_stats.json`` and the one-line exit summary on stderr."""
    stats = _stats(bridge, spec, wall, cpu0, extra)
    if spec.out is not None:
        _write_json(spec.out / "bridge_stats.json", stats)
    problems = {k: v["problems"] for k, v in stats["vehicles"].items() if v["problems"]}
    summary = ", ".join(f"{k}: {n}" for k, n in problems.items()) or "none"
    print(
        f"sitl-bridge: stopped at t={bridge.now:.2f} s sim, {wall:.1f} s wall; "
        f"dropped/refused inputs: {summary}",
        file=sys.stderr,
        flush=True,
    )
    return stats
