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
import errno
import json
import os
import signal
import socket
import subprocess
import sys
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

if TYPE_CHECKING:
    from sitl_bridge.impairment import Impairment

# Exit codes of the harness: 0 all good; 1 a safety criterion failed; 3 a process failed.
EXIT_OK = 0
EXIT_SAFETY = 1
EXIT_PROCESS = 3

_PATH_KEYS = {"key_file", "password_file", "ca_file", "cert_file", "signing_key_file"}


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


@dataclass
class Child:
    vehicle: str
    proc: subprocess.Popen
    log: Path
    flight_log_dir: Path
    killed_at: float | None = None
    exit_code: int | None = None


@dataclass
class SitlRun:
    config: FleetConfig
    config_path: Path
    options: SitlOptions
    bridge: BridgeProcess | None = None
    children: dict[str, Child] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    netns: dict | None = None
    """``--netns``: impairment settings and link counters (metrics.json ``impairment``)."""


def effective_config(
    source: Path, out: Path, overrides: tuple[tuple[str, str, object], ...] = ()
) -> Path:
    """The fleet file the processes read: the source, or a copy with ``overrides`` in ``out``.

    Relative secret paths are made absolute so the copy reads the same keys.
    """
    if not overrides:
        return source
    from sitl_bridge.fleet.sweep_toml import dumps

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


def mission_offset_s(config: FleetConfig) -> float:
    """Bridge time of mission time 0 (companions start on the autopilot clock in SITL)."""
    link = parse_link_section(config)
    if link.start is not StartRule.AUTOPILOT_CLOCK:
        raise ConfigError(
            'link.start: fleet sitl needs start = "autopilot_clock" so every '
            "companion starts on the same simulated tick"
        )
    return link.start_at_s


def run_processes(run: SitlRun, progress: Callable[[str], None] | None = None) -> None:
    """Start the bridge and the companions, wait for the mission, always tear down."""
    opts, config = run.options, run.config
    out = opts.out
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    clock = "--lockstep" if opts.lockstep else "--realtime"
    offset = mission_offset_s(config)
    duration = config.mission.duration_s
    budget = opts.wall_timeout_s or (offset + duration + 90.0) * (3.0 if opts.lockstep else 1.5)
    started = time.monotonic()
    say = progress or (lambda _line: None)
    topo = None
    try:
        if opts.netns is not None:
            topo = netns_up(run)
            config = run.config
            say(f"namespaces up (run {topo.run_id}): {opts.netns}")
        run.bridge = BridgeProcess(
            ["--config", str(run.config_path), clock, "--out", str(out / "bridge")]
        )
        run.bridge.start(timeout=180.0)
        say(f"bridge up (pid {run.bridge.pid}, {clock[2:]})")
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
        truth = out / "bridge" / "states.csv"
        last_report = 0.0
        while True:
            now = _latest_time(truth) - offset
            for vid, at in opts.kill:
                child = run.children[vid]
                if child.killed_at is None and now >= at and child.proc.poll() is None:
                    child.proc.kill()
                    child.killed_at = now
                    say(f"killed {vid}'s companion at t = {now:.1f} s")
            alive = [c for c in run.children.values() if c.proc.poll() is None]
            if time.monotonic() - last_report > 2.0:
                last_report = time.monotonic()
                say(
                    f"t = {now:6.1f} / {duration:g} s, companions running "
                    f"{len(alive)}/{len(run.children)}"
                )
            if not alive:
                break
            if run.bridge.proc.poll() is not None:
                run.failures.append(f"sitl-bridge exited early ({run.bridge.proc.returncode})")
                break
            if time.monotonic() - started > budget:
                run.failures.append(f"mission not completed within {budget:.0f} s of wall time")
                break
            time.sleep(0.2)
    finally:
        teardown(run)
        if topo is not None:
            netns_down(run, topo)
        run.wall_s = time.monotonic() - started
    for child in run.children.values():
        if child.killed_at is not None:
            run.failures.append(
                f"{child.vehicle}: companion killed at t = {child.killed_at:.1f} s"
                " (vehicle lost to the fleet)"
            )
        elif child.exit_code not in (0, None):
            run.failures.append(
                f"{child.vehicle}: companion exited {child.exit_code} (see {child.log})"
            )
    _write_processes(run)


def teardown(run: SitlRun, grace_s: float = 15.0) -> None:
    """SIGTERM companions, SIGINT the bridge, SIGKILL stragglers; idempotent."""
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
    if run.bridge is not None:
        run.bridge.close()


def _latest_time(path: Path) -> float:
    """Bridge time of the last complete row of ``states.csv`` (cheap: reads the tail)."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read().decode(errors="replace").splitlines()
    except OSError:
        return -1e9
    for line in reversed(tail[:-1] if tail else []):
        head = line.split(",", 1)[0]
        with contextlib.suppress(ValueError):
            return float(head)
    return -1e9


def _write_processes(run: SitlRun) -> None:
    entries = {}
    for v in run.config.vehicles:
        child = run.children.get(v.id)
        entries[v.id] = {
            "pid": None if child is None else child.proc.pid,
            "exit_code": None if child is None else child.exit_code,
            "killed_at_s": None if child is None else child.killed_at,
            "mavlink": v.mavlink_url,
            "mesh": f"{v.mesh_address[0]}:{v.mesh_address[1]}",
            "log": None if child is None else str(child.log),
            "flight_log_dir": None if child is None else str(child.flight_log_dir),
        }
    doc = {
        "bridge": {
            "pid": None if run.bridge is None or run.bridge.proc is None else run.bridge.pid,
            "out": str(run.options.out / "bridge"),
        },
        "companions": entries,
        "config": str(run.config_path),
    }
    (run.options.out / "processes.json").write_text(json.dumps(doc, indent=2) + "\n")


def ports_in_use(config: FleetConfig, bind_base_port: int) -> list[str]:
    """UDP ports of the fleet still bound by someone (after teardown there should be none)."""
    from companion.link.url import parse_link_url

    busy = []
    for v in config.vehicles:
        ports = [(v.mesh_address[0], v.mesh_address[1]), ("127.0.0.1", bind_base_port + v.index)]
        url = parse_link_url(v.mavlink_url)
        if url.scheme == "udpin":
            ports.append((url.host, url.port))
        for host, port in ports:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind((host, port))
                except OSError as exc:
                    if exc.errno != errno.EADDRNOTAVAIL:  # a namespace's address, gone with it
                        busy.append(f"{v.id} {host}:{port}")
    return busy


def start_run(config_path: Path, options: SitlOptions) -> SitlRun:
    options.out.mkdir(parents=True, exist_ok=True)
    overrides = options.overrides
    if options.mqtt_url is not None:
        overrides = (*overrides, ("mqtt", "url", options.mqtt_url))
    path = effective_config(config_path, options.out, overrides)
    config = load_fleet_config(path)
    mission_offset_s(config)
    known = set(config.ids)
    for vid, _ in options.kill:
        if vid not in known:
            raise ConfigError(f"--kill: unknown vehicle {vid!r}")
    return SitlRun(config, path, options)
