"""``fleet sitl``: the whole fleet as real processes — one bridge, one companion per drone.

The harness starts ``sitl-bridge`` (lockstep or real time), waits until every endpoint is bound,
starts one ``companion`` process per vehicle, watches them fly the mission, then stops
everything and scores the bridge's ground truth with the same metrics and writer as
``fleet sim``. Teardown is the same on success, failure and Ctrl-C: companions get SIGTERM
(they hand their vehicle to PX4), the bridge SIGINT (it flushes and closes its sockets), and
anything still alive after a grace period is SIGKILLed; the bound ports are then checked free.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

from companion.config import ConfigError
from companion.settings import parse_link_section
from sitl_bridge.bridge.harness import BridgeProcess
from sitl_bridge.bridge.mission_clock import STDIN, format_line
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.sitl.netns import netns_down, netns_up, spawn
from sitl_bridge.fleet.sitl.run import STALL_S, Child, SitlError, SitlRun
from sitl_bridge.fleet.sitl.start import agreed_offset_s, fleet_ports, mission_offset_s
from sitl_bridge.fleet.sitl.watch import Watch, latest_time


def _start_autopilots(run: SitlRun, clock: str, say: Callable[[str], None]) -> None:
    """The bridge (ready line) or one PX4 per vehicle (ground truth flowing); SitlError if not."""
    logs = run.options.out / "logs"
    if run.options.autopilot == "px4":
        from sitl_bridge.px4sitl.fleet import Px4Fleet
        from sitl_bridge.px4sitl.instance import Px4Error

        run.px4 = Px4Fleet(run.config, run.options.px4_build, run.options.out)  # type: ignore[arg-type]
        try:
            run.px4.start(say)
        except (Px4Error, OSError) as exc:
            _process_failure(run, str(exc))
            raise SitlError(str(exc)) from None
        return
    args = ["--config", str(run.config_path), clock, "--out", str(run.options.out / "bridge")]
    if mission_offset_s(run.config) is None:  # agreed by the companions: told once read
        args += ["--mission-zero", STDIN]
    run.bridge = BridgeProcess(args)
    try:
        run.bridge.start(timeout=180.0)
    except RuntimeError:
        tail = [line.strip() for line in run.bridge.stderr().splitlines() if line.strip()]
        message = (
            f"sitl-bridge did not start ({tail[-1] if tail else 'not ready in 180 s'}); "
            f"see {logs / 'bridge.log'}"
        )
        _process_failure(run, message)
        raise SitlError(message) from None
    say(f"bridge up (pid {run.bridge.pid}, {clock[2:]})")


def _autopilot_ended(run: SitlRun) -> str | None:
    if run.px4 is not None:
        return run.px4.failed()
    if run.bridge is not None and run.bridge.proc.poll() is not None:
        return f"sitl-bridge exited early ({run.bridge.proc.returncode})"
    return None


def run_processes(run: SitlRun, progress: Callable[[str], None] | None = None) -> None:
    """Start the bridge and the companions, wait for the mission, always tear down."""
    opts, config = run.options, run.config
    logs = opts.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    clock = "--lockstep" if opts.lockstep else "--realtime"
    offset, agreed = _start_offset(run)
    duration = config.mission.duration_s
    # Lockstep runs as fast as the host allows, so a loaded host stretches the wall time without
    # anything being wrong: the budget is loose and a stall watchdog (simulated time standing
    # still) catches real hangs. Real time has to keep up with the wall clock.
    ahead = 10.0 if agreed else offset
    budget = opts.wall_timeout_s or (ahead + duration + 90.0) * (30.0 if opts.lockstep else 1.5)
    started = time.monotonic()
    say = progress or (lambda _line: None)
    topo = None
    try:
        if opts.netns is not None:
            topo = netns_up(run)
            config = run.config
            say(f"namespaces up (run {topo.run_id}): {opts.netns}")
        _start_autopilots(run, clock, say)
        _start_companions(run, config, topo, logs)
        say(f"{len(run.children)} companions started")
        _write_processes(run)
        watch = Watch(run, run.truth_path, offset)
        offset = _watch_mission(run, watch, agreed, started, budget, say)
    finally:
        teardown(run)
        if topo is not None:
            netns_down(run, topo)
        run.wall_s = time.monotonic() - started
        _write_processes(run)  # also when interrupted: the pids and exit codes are the record
    if opts.lockstep:
        _silent_from(run, offset)
    _judge_children(run)
    _write_processes(run)


def _start_offset(run: SitlRun) -> tuple[float, bool]:
    """Bridge time of mission time 0 as far as known before the start, and whether the
    companions agree it over the mesh (then inf until their logs say)."""
    if run.options.autopilot == "px4":
        # refined from the PX4 boots and then the flight logs (fleet/sitl/px4.py)
        return parse_link_section(run.config).start_at_s, False
    offset = mission_offset_s(run.config)
    if offset is None:
        return math.inf, True  # until the companions' agreed start is read from their logs
    return offset, False


def _start_companions(run: SitlRun, config, topo, logs) -> None:
    """One ``companion`` process per vehicle (in its namespace with ``--netns``), niced by
    ``[sitl] companion_nice`` below the bridge."""
    nice = load_simulation_config(run.config).sitl.companion_nice
    for v in config.vehicles:
        log = logs / f"{v.id}.log"
        flight_dir = logs / v.id
        args = [
            sys.executable,
            "-m",
            "companion.cli",
            "--config",
            str(run.config_path),
            "--vehicle",
            v.id,
            "--log",
            str(flight_dir),
            "-v",
        ]
        if run.options.lockstep:
            args.append("--lockstep")
        with log.open("w") as fh:
            proc = spawn(
                topo, v.id, args, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
            )
        _renice(proc.pid, nice)
        run.children[v.id] = Child(v.id, proc, log, flight_dir)


def _renice(pid: int, increment: int) -> None:
    """The companion ``increment`` nicer than the harness (and the bridge it started); raising
    niceness needs no privilege. A process already gone is left to the watch to report."""
    if increment <= 0:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.setpriority(os.PRIO_PROCESS, pid, os.getpriority(os.PRIO_PROCESS, 0) + increment)


def _watch_mission(run: SitlRun, watch: Watch, agreed: bool, started, budget, say) -> float:
    """Until every companion has exited (or the autopilot ended, the budget ran out, the
    simulation stalled): kill drills, progress lines. Returns mission time 0's bridge time."""
    truth = run.truth_path
    last_report, last_phase = 0.0, ""
    progress_t, progress_wall = -math.inf, time.monotonic()
    while True:
        if run.px4 is not None:
            from sitl_bridge.fleet.sitl.px4 import live_mission_zero

            watch.offset = live_mission_zero(run, watch.offset)
        elif agreed and not math.isfinite(watch.offset):
            found = agreed_offset_s(run)
            watch.offset = math.inf if found is None else found
            if found is not None and run.bridge is not None:
                run.bridge.tell(format_line(found))  # the wind's schedule is mission time
        offset = run.mission_offset_s = watch.offset
        bridge_now = latest_time(truth)
        now = bridge_now - offset
        _kill_due(run, now, say)
        alive = [c for c in run.children.values() if c.proc.poll() is None]
        for child in run.children.values():
            if child.ended_s is None and child.proc.poll() is not None:
                child.ended_s = time.monotonic() - started
        line = watch.line(len(alive))
        phase = line.split(":", 1)[0]
        if phase != last_phase or time.monotonic() - last_report > 2.0:
            last_report, last_phase = time.monotonic(), phase
            say(line)  # every phase as it starts, and the live figures every 2 s
        if not alive:
            return offset
        ended = _autopilot_ended(run)
        if ended:
            _process_failure(run, ended)
            return offset
        if time.monotonic() - started > budget:
            run.failures.append(f"mission not completed within {budget:.0f} s of wall time")
            return offset
        if bridge_now > progress_t:
            progress_t, progress_wall = bridge_now, time.monotonic()
        elif time.monotonic() - progress_wall > STALL_S:
            run.failures.append(
                f"simulation stalled: t = {now:.1f} s did not advance for {STALL_S:.0f} s"
            )
            return offset
        time.sleep(0.2)


def _kill_due(run: SitlRun, now: float, say) -> None:
    """``--kill VEHICLE@T``: SIGKILL that companion once mission time ``T`` is reached."""
    for vid, at in run.options.kill:
        child = run.children[vid]
        if child.killed_at is None and now >= at and child.proc.poll() is None:
            child.proc.kill()
            child.killed_at = now
            say(f"killed {vid}'s companion at t = {now:.1f} s")


def _judge_children(run: SitlRun) -> None:
    """A killed companion is a lost vehicle (a safety verdict); any other non-zero exit a
    process failure."""
    for child in run.children.values():
        if child.killed_at is not None:
            at = child.killed_at if child.silent_from is None else child.silent_from
            run.failures.append(
                f"{child.vehicle}: companion killed at t = {at:.2f} s (vehicle lost to the fleet)"
            )
        elif child.exit_code not in (0, None):
            _process_failure(
                run, f"{child.vehicle}: companion exited {child.exit_code} (see {child.log})"
            )


_DETACHED = re.compile(
    r"vehicle (\S+): lockstep companion did not answer t=([0-9.]+) s within .* detached"
)


def _silent_from(run: SitlRun, offset: float) -> None:
    """Each killed companion's first unanswered tick, from the bridge's detach line."""
    try:
        text = (run.options.out / "logs" / "bridge.log").read_text()
    except OSError:
        return
    for match in _DETACHED.finditer(text):
        child = run.children.get(match.group(1))
        t = float(match.group(2)) - offset
        if child is None or child.killed_at is None or child.silent_from is not None:
            continue
        if t >= child.killed_at - 1e-9:
            child.silent_from = t


def _process_failure(run: SitlRun, message: str) -> None:
    run.failures.append(message)
    run.process_failures.append(message)


def teardown(run: SitlRun, grace_s: float = 15.0) -> None:
    """SIGTERM companions, SIGINT the bridge, SIGKILL stragglers; idempotent.

    A second Ctrl-C (or a SIGTERM) while this runs is held until it is done: interrupting the
    teardown is what would leave processes and ports behind.
    """
    with _signals_deferred():
        _teardown(run, grace_s)


@contextlib.contextmanager
def _signals_deferred(signums=(signal.SIGINT, signal.SIGTERM)):
    """Hold these signals while the block runs, then act on them as they would have."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous = {sig: signal.signal(sig, lambda n, _f: pending.append(n)) for sig in signums}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for sig in dict.fromkeys(pending):
        handler = previous[sig]
        if callable(handler):
            handler(sig, None)
        elif handler == signal.SIG_DFL:
            os.kill(os.getpid(), sig)


def _teardown(run: SitlRun, grace_s: float) -> None:
    began = time.monotonic()
    for child in run.children.values():
        if child.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                child.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in run.children.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(max(0.0, deadline - time.monotonic()))
        if child.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGKILL)
            child.proc.wait(5)
        child.exit_code = child.proc.returncode
    run.teardown_s["companions"] = time.monotonic() - began
    if run.px4 is not None:
        run.px4.close()
    if run.bridge is not None:
        run.bridge.close()
        _save_bridge_log(run)
    run.teardown_s["total"] = time.monotonic() - began


def _save_bridge_log(run: SitlRun) -> None:
    """The bridge's stdout and stderr as ``logs/bridge.log`` (the harness's temp file goes)."""
    bridge = run.bridge
    if bridge is None or bridge.proc is None:
        return
    text = "\n".join(bridge.stdout_lines) + "\n" + bridge.stderr()
    with contextlib.suppress(OSError):
        (run.options.out / "logs" / "bridge.log").write_text(text)


def _write_processes(run: SitlRun) -> None:
    try:
        ports = fleet_ports(run.config)
    except ConfigError:
        ports = {}
    entries = {}
    for v in run.config.vehicles:
        child = run.children.get(v.id)
        entries[v.id] = {
            "pid": None if child is None else child.proc.pid,
            "exit_code": None if child is None else child.exit_code,
            "killed_at_s": None if child is None else child.killed_at,
            "silent_from_s": None if child is None else child.silent_from,
            "ended_after_s": None if child is None else child.ended_s,
            "mavlink": v.mavlink_url,
            "mesh": f"{v.mesh_address[0]}:{v.mesh_address[1]}",
            "ports": {k: f"{h}:{p}" for k, (h, p) in ports.get(v.id, {}).items()},
            "log": None if child is None else str(child.log),
            "flight_log_dir": None if child is None else str(child.flight_log_dir),
        }
    doc = {
        "bridge": {
            "pid": None if run.bridge is None or run.bridge.proc is None else run.bridge.pid,
            "exit_code": None
            if run.bridge is None or run.bridge.proc is None
            else run.bridge.proc.returncode,
            "out": str(run.options.out / "bridge"),
            "log": str(run.options.out / "logs" / "bridge.log"),
        },
        "companions": entries,
        "px4": None if run.px4 is None else run.px4.describe(),
        "teardown_s": run.teardown_s,
        "config": str(run.config_path),
    }
    (run.options.out / "processes.json").write_text(json.dumps(doc, indent=2) + "\n")
