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
import csv
import errno
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from companion.config import ConfigError, FleetConfig, load_fleet_config
from companion.settings import StartRule, parse_link_section
from sitl_bridge.bridge.harness import BridgeProcess
from sitl_bridge.fleet.sitl_netns import netns_down, netns_up, spawn
from sitl_bridge.fleet.sitl_watch import Watch, latest_time

if TYPE_CHECKING:
    from sitl_bridge.impairment import Impairment
    from sitl_bridge.px4sitl.fleet import Px4Fleet

# Exit codes of the harness: 0 all good; 1 a safety criterion failed; 3 a process failed.
EXIT_OK = 0
EXIT_SAFETY = 1
EXIT_PROCESS = 3

STALL_S = 300.0
"""Wall seconds without simulated time advancing (start-up included) before a run is failed."""


class SitlError(Exception):
    """The run cannot go on (the bridge did not start): one line for the user, exit 3."""


_PATH_KEYS = {
    "key_file",
    "password_file",
    "ca_file",
    "cert_file",
    "signing_key_file",
    "command_key_file",
}


@dataclass(frozen=True)
class SitlOptions:
    out: Path
    """Run directory."""
    lockstep: bool = True
    """Simulated time advancing with the companions (deterministic) or the wall clock."""
    mqtt_url: str | None = None
    """Operator broker for every companion (overrides ``[mqtt] url``)."""
    overrides: tuple[tuple[str, str, object], ...] = ()
    """(section, key, value) set in the fleet file every process reads, e.g.
    ``("controller", "collision_avoidance", False)`` or ``("safety", "filter", "off")``."""
    kill: tuple[tuple[str, float], ...] = ()
    """(vehicle, mission time): SIGKILL that vehicle's companion then (failure tests)."""
    wall_timeout_s: float | None = None
    """Give up after this much wall time (default: generous for the clock mode)."""
    netns: Impairment | None = None
    """Each companion in its own network namespace, the mesh impaired (sitl_netns.py);
    None: everything on loopback."""
    autopilot: str = "bridge"
    """``bridge``: the emulated PX4s of one sitl-bridge; ``px4``: one real PX4 SIH per vehicle."""
    px4_build: Path | None = None
    """``--px4``: PX4's ``build/px4_sitl_default`` directory (``autopilot = "px4"``)."""


@dataclass
class Child:
    vehicle: str
    proc: subprocess.Popen
    log: Path
    flight_log_dir: Path
    killed_at: float | None = None
    exit_code: int | None = None
    ended_s: float | None = None
    """Wall seconds after the harness started when it was seen exited."""
    silent_from: float | None = None
    """Lockstep, killed: mission time of the first tick it did not answer (the bridge's log);
    ``killed_at`` is when the harness saw it due, from a ground truth flushed once a second."""


@dataclass
class SitlRun:
    config: FleetConfig
    config_path: Path
    options: SitlOptions
    bridge: BridgeProcess | None = None
    children: dict[str, Child] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    process_failures: list[str] = field(default_factory=list)
    """The subset of ``failures`` that are a process failing (exit 3, not a safety verdict)."""
    wall_s: float = 0.0
    teardown_s: dict[str, float] = field(default_factory=dict)
    """Wall seconds the teardown took until the companions were gone, and in total."""
    netns: dict | None = None
    """``--netns``: impairment settings and link counters (metrics.json ``impairment``)."""
    mission_offset_s: float | None = None
    """Bridge time of mission time 0 as the run found it (``start = "fleet"``: agreed)."""
    px4: Px4Fleet | None = None
    """``--autopilot px4``: the PX4 processes and their ground-truth recorder."""
    mission_zero_s: float | None = None
    """Mission time 0 on the ground truth's ``t`` axis (None: the bridge's, from [link])."""
    mission_zeros: dict[str, float] = field(default_factory=dict)
    """``--autopilot px4``: each companion's mission time 0 on that axis (its flight log)."""

    @property
    def truth_path(self) -> Path:
        """The ground truth ``states.csv`` of this run (the bridge's or PX4 SIH's)."""
        if self.options.autopilot == "px4":
            return self.options.out / "px4" / "states.csv"
        return self.options.out / "bridge" / "states.csv"


def effective_config(
    source: Path, out: Path, overrides: tuple[tuple[str, str, object], ...] = ()
) -> Path:
    """The fleet file the processes read: the source, or a copy with ``overrides`` in ``out``.

    Relative secret paths are made absolute so the copy reads the same keys.
    """
    if not overrides:
        return source
    from sitl_bridge.fleet.sweep.toml import dumps

    data = tomllib.loads(source.read_text())
    for section, key, value in overrides:
        data.setdefault(section, {})[key] = value
    for table in (
        data.get("mesh", {}),
        data.get("mqtt", {}),
        data.get("link", {}),
        data.get("sitl", {}),
    ):
        for key in _PATH_KEYS & set(table):
            path = Path(table[key]).expanduser()
            if not path.is_absolute():
                table[key] = str((source.parent / path).resolve())
    target = out / "fleet.toml"
    changed = ", ".join(f"[{section}] {key} = {value!r}" for section, key, value in overrides)
    target.write_text(dumps(data, header=f"fleet sitl: {source} with {changed}"))
    return target


def mission_offset_s(config: FleetConfig) -> float | None:
    """Bridge time of mission time 0: ``start_at_s`` on the autopilot clock; None when the
    companions agree it over the mesh (``start = "fleet"``: :func:`agreed_offset_s`)."""
    link = parse_link_section(config)
    if link.start is StartRule.FLEET:
        return None
    if link.start is not StartRule.AUTOPILOT_CLOCK:
        raise ConfigError(
            'link.start: fleet sitl needs start = "autopilot_clock" or "fleet" so every '
            "companion starts on the same simulated tick"
        )
    return link.start_at_s


_AGREED = re.compile(r"fleet start agreed: mission time 0 at fleet time ([0-9.]+)")


def agreed_offset_s(run: SitlRun) -> float | None:
    """``start = "fleet"``: bridge time of the start the companions agreed. Lockstep: the first
    companion's log line against the bridge's fixed epoch (exact). Real time: the first flying
    row of a flight log, its state's boot stamp less the autopilot's boot offset minus its
    mission time (the bridge's clock may lag the wall clock under load, so no Unix base)."""
    from sitl_bridge.autopilot.timesync import LOCKSTEP_EPOCH_UNIX_US

    if not run.options.lockstep:
        return _offset_from_flight_logs(run)
    for child in run.children.values():
        with contextlib.suppress(OSError):
            match = _AGREED.search(child.log.read_text(errors="replace"))
            if match:
                return float(match.group(1)) - LOCKSTEP_EPOCH_UNIX_US / 1e6
    return None


def _offset_from_flight_logs(run: SitlRun) -> float | None:
    from sitl_bridge.config import load_simulation_config

    boot = load_simulation_config(run.config).sitl.boot_offsets_s
    for vid, child in run.children.items():
        for path in sorted(child.flight_log_dir.glob(f"{vid}-*.csv")):
            if path.name.endswith(".events.csv"):
                continue
            with contextlib.suppress(OSError, ValueError, KeyError), path.open() as fh:
                for row in csv.DictReader(fh):
                    if row["mode"] == "flying":
                        bridge_s = float(row["state_boot_ms"]) / 1000.0 - boot.get(vid, 0.0)
                        return bridge_s - float(row["t"])
    return None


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
    run.bridge = BridgeProcess(
        ["--config", str(run.config_path), clock, "--out", str(run.options.out / "bridge")]
    )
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
    out = opts.out
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    clock = "--lockstep" if opts.lockstep else "--realtime"
    if opts.autopilot == "px4":
        # refined from the PX4 boots and then the flight logs (px4sitl.harness)
        offset, agreed = parse_link_section(config).start_at_s, False
    else:
        offset = mission_offset_s(config)
        agreed = offset is None
        if offset is None:
            offset = math.inf  # until the companions' agreed start is read from their logs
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
            if opts.lockstep:
                args.append("--lockstep")
            with log.open("w") as fh:
                proc = spawn(
                    topo, v.id, args, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
                )
            run.children[v.id] = Child(v.id, proc, log, flight_dir)
        say(f"{len(run.children)} companions started")
        _write_processes(run)
        truth = run.truth_path
        watch = Watch(run, truth, offset)
        last_report, last_phase = 0.0, ""
        progress_t, progress_wall = -math.inf, time.monotonic()
        while True:
            if run.px4 is not None:
                from sitl_bridge.px4sitl.harness import live_mission_zero

                watch.offset = live_mission_zero(run, watch.offset)
            elif agreed and not math.isfinite(watch.offset):
                found = agreed_offset_s(run)
                watch.offset = math.inf if found is None else found
            offset = run.mission_offset_s = watch.offset
            bridge_now = latest_time(truth)
            now = bridge_now - offset
            for vid, at in opts.kill:
                child = run.children[vid]
                if child.killed_at is None and now >= at and child.proc.poll() is None:
                    child.proc.kill()
                    child.killed_at = now
                    say(f"killed {vid}'s companion at t = {now:.1f} s")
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
                break
            ended = _autopilot_ended(run)
            if ended:
                _process_failure(run, ended)
                break
            if time.monotonic() - started > budget:
                run.failures.append(f"mission not completed within {budget:.0f} s of wall time")
                break
            if bridge_now > progress_t:
                progress_t, progress_wall = bridge_now, time.monotonic()
            elif time.monotonic() - progress_wall > STALL_S:
                run.failures.append(
                    f"simulation stalled: t = {now:.1f} s did not advance for {STALL_S:.0f} s"
                )
                break
            time.sleep(0.2)
    finally:
        teardown(run)
        if topo is not None:
            netns_down(run, topo)
        run.wall_s = time.monotonic() - started
        _write_processes(run)  # also when interrupted: the pids and exit codes are the record
    if opts.lockstep:
        _silent_from(run, offset)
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
    _write_processes(run)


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


def fleet_ports(config: FleetConfig) -> dict[str, dict[str, tuple[str, int]]]:
    """Per vehicle, the UDP ports of a run as the bridge resolves them: its API (and GCS) link,
    the companion's ``udpin`` port, the mesh port."""
    from sitl_bridge.bridge.endpoints import resolve_endpoints
    from sitl_bridge.config import load_simulation_config

    sitl = load_simulation_config(config).sitl
    endpoints = {
        e.vehicle_id: e for e in resolve_endpoints(config, sitl, config.vehicles, sitl.gcs)
    }
    out: dict[str, dict[str, tuple[str, int]]] = {}
    for v in config.vehicles:
        e = endpoints[v.id]
        ports = {"bridge": (e.bind[0], e.bind[1])}
        if e.gcs_bind is not None:
            ports["gcs"] = (e.gcs_bind[0], e.gcs_bind[1])
        scheme, _, rest = v.mavlink_url.partition(":")
        if scheme in ("udpin", "udp"):
            host, _, port = rest.rpartition(":")
            ports["companion"] = (host, int(port))
        ports["mesh"] = (v.mesh_address[0], v.mesh_address[1])
        out[v.id] = ports
    return out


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


def ports_in_use(config: FleetConfig) -> list[str]:
    """UDP ports of the fleet still bound by someone (after teardown there should be none),
    resolved as the bridge does (per-vehicle endpoints, ``udpout`` links, the GCS links)."""
    busy = []
    for vid, ports in fleet_ports(config).items():
        for host, port in ports.values():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind((host, port))
                except OSError as exc:
                    if exc.errno != errno.EADDRNOTAVAIL:  # a namespace's address, gone with it
                        busy.append(f"{vid} {host}:{port}")
    return busy


def start_run(config_path: Path, options: SitlOptions) -> SitlRun:
    # Everything that can be refused is refused before the run directory is created.
    source = load_fleet_config(config_path)
    if options.autopilot == "px4":
        from sitl_bridge.px4sitl.harness import check_options

        check_options(source, options)
    else:
        mission_offset_s(source)
    known = set(source.ids)
    for vid, _ in options.kill:
        if vid not in known:
            raise ConfigError(
                f"--kill: unknown vehicle {vid!r} (vehicles: {', '.join(source.ids)})"
            )
    busy = ports_in_use(source)
    if busy:
        raise SitlError(f"ports already in use: {', '.join(busy)}")
    options.out.mkdir(parents=True, exist_ok=True)
    overrides = options.overrides
    if options.mqtt_url is not None:
        overrides = (*overrides, ("mqtt", "url", options.mqtt_url))
    path = effective_config(config_path, options.out, overrides)
    config = load_fleet_config(path) if path != config_path else source
    if options.autopilot != "px4":
        mission_offset_s(config)
    return SitlRun(config, path, options)
