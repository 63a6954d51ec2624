"""``fleet sitl --autopilot px4``: one real PX4 SIH per vehicle, its ground truth recorded.

:class:`Px4Fleet` replaces ``sitl-bridge`` in the harness (``sitl_bridge/fleet/sitl/``): it
starts instance k for vehicle k with its home at the vehicle's start in the fleet's geodetic
frame (``[fleet] origin`` + ``initial``, through :mod:`companion.frames`), ``[sitl.params]`` and
``[sitl.px4_params]`` as PX4 boot parameters, and records SIH's ground truth (:mod:`.truth`).
The companions then run against them unchanged. Real time only: SIH keeps its own clock.
"""

from __future__ import annotations

import contextlib
import errno
import socket
import time
from pathlib import Path

from companion.config import FleetConfig
from sitl_bridge.config import load_simulation_config
from sitl_bridge.px4sitl.instance import (
    Px4Error,
    Px4Instance,
    check_fleet,
    home_of,
    instance_ports,
    instances_of,
    px4_binary,
)
from sitl_bridge.px4sitl.truth import TruthRecorder

BOOT_TIMEOUT_S = 120.0
"""Wall seconds for every instance to send ground truth (a loaded 2-core host boots 8 in ~20 s)."""


class Px4Fleet:
    """The PX4 processes and the ground-truth recorder of one run; :meth:`close` is idempotent."""

    def __init__(self, config: FleetConfig, build_dir: Path, out: Path) -> None:
        check_fleet(config)
        self.config = config
        self.binary = px4_binary(build_dir)
        self.out = out
        self.truth_path = out / "px4" / "states.csv"
        self.instances: list[Px4Instance] = []
        self.recorder: TruthRecorder | None = None
        self.exit_codes: dict[str, int | None] = {}

    def start(self, say) -> None:
        """Start every instance and wait until each streams ground truth; Px4Error if not."""
        busy = busy_ports(self.config)
        if busy:
            raise Px4Error(
                f"PX4 ports already in use ({', '.join(busy[:4])}): another PX4 or fleet runs"
            )
        sitl = load_simulation_config(self.config).sitl
        params = {**sitl.params, **sitl.px4_params}
        (self.out / "px4").mkdir(parents=True, exist_ok=True)
        self.recorder = TruthRecorder(self.config, self.truth_path)
        instances = instances_of(self.config)
        delays = start_delays(sitl.boot_offsets_s, self.config.ids)
        started = time.monotonic()
        for v in sorted(self.config.vehicles, key=lambda v: delays[v.id]):
            time.sleep(max(0.0, started + delays[v.id] - time.monotonic()))
            inst = Px4Instance(
                v.id,
                v.index,
                instances[v.id],
                self.out / "px4" / v.id,
                self.out / "logs" / f"px4-{v.id}.log",
            )
            inst.start(self.binary, home_of(self.config, v.index), params)
            self.instances.append(inst)
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while not all(self.recorder.heard(i.index) for i in self.instances):
            dead = [i for i in self.instances if not i.alive()]
            if dead:
                raise Px4Error(
                    f"PX4 for {dead[0].vehicle} exited {dead[0].proc.returncode} while booting "  # type: ignore[union-attr]
                    f"({dead[0].log_tail()}); see {dead[0].log}"
                )
            if time.monotonic() > deadline:
                quiet = [i.vehicle for i in self.instances if not self.recorder.heard(i.index)]
                raise Px4Error(
                    f"no ground truth from PX4 for {', '.join(quiet)} within "
                    f"{BOOT_TIMEOUT_S:.0f} s; see {self.out / 'logs'}"
                )
            time.sleep(0.2)
        say(f"{len(self.instances)} PX4 SIH instance(s) up ({self.binary})")

    def failed(self) -> str | None:
        """One line if a PX4 process ended during the run."""
        for inst in self.instances:
            if not inst.alive():
                return f"PX4 for {inst.vehicle} exited early ({inst.proc.returncode})"  # type: ignore[union-attr]
        return None

    def latest_t(self) -> float:
        """Host seconds since the recorder started (the ``t`` axis of states.csv)."""
        return -1e9 if self.recorder is None else time.monotonic() - self.recorder.epoch

    def close(self) -> None:
        for inst in self.instances:
            inst.signal(15)  # all at once: each takes about a second to shut down
        for inst in self.instances:
            self.exit_codes[inst.vehicle] = inst.stop()
        if self.recorder is not None:
            self.recorder.close()

    def describe(self) -> dict:
        """processes.json's ``px4`` entry."""
        offsets = self.recorder.boot_offsets() if self.recorder else {}
        return {
            "binary": str(self.binary),
            "states": str(self.truth_path),
            "epoch_unix": None if self.recorder is None else self.recorder.epoch_unix,
            "instances": {
                i.vehicle: {
                    "instance": i.instance,
                    "mav_sys_id": i.index + 1,
                    "pid": i.pid,
                    "exit_code": self.exit_codes.get(i.vehicle),
                    "workdir": str(i.workdir),
                    "log": str(i.log),
                    "home": list(home_of(self.config, i.index)),
                    "boot_at_s": offsets.get(i.vehicle),
                    "ports": instance_ports(i.instance),
                }
                for i in self.instances
            },
        }


def start_delays(boot_offsets_s: dict[str, float], ids) -> dict[str, float]:
    """Wall seconds after the first PX4 each vehicle's PX4 starts, so that its boot clock reads
    ``[sitl.boot_offsets_s]`` further than the fleet's latest-started one, as the emulator's
    do: the largest offset boots first. Without the table every PX4 starts at once."""
    latest = max((boot_offsets_s.get(v, 0.0) for v in ids), default=0.0)
    return {v: latest - boot_offsets_s.get(v, 0.0) for v in ids}


def busy_ports(config: FleetConfig, companions: bool = False) -> list[str]:
    """Ports PX4 instances of this fleet bind (and the recorder's) that someone holds; with
    ``companions`` also each companion's MAVLink and mesh port (after a run: all must be free)."""
    out = []
    instances = instances_of(config)
    for v in config.vehicles:
        ports = instance_ports(instances[v.id])
        check = {n: ("127.0.0.1", ports[n]) for n in ("onboard_local", "gcs_local", "sih_local")}
        check["truth"] = ("127.0.0.1", ports["truth"])
        if companions:
            check["companion"] = ("0.0.0.0", ports["onboard_remote"])
            check["mesh"] = v.mesh_address
        for name, addr in check.items():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(addr)
                except OSError as exc:
                    if exc.errno != errno.EADDRNOTAVAIL:
                        out.append(f"{v.id} {name} {addr[0]}:{addr[1]}")
    return out


def _clock_pairs(path: Path) -> list[tuple[float, float]]:
    """(``wall_time``, ``t``) of a flight log's mission rows; [] when it cannot be read."""
    from companion.recorder import read_flight_log

    with contextlib.suppress(OSError, ValueError, KeyError):
        header, rows = read_flight_log(path)
        col_t, col_w = header.index("t"), header.index("wall_time")
        return [
            (float(r[col_w]), float(r[col_t]))
            for r in rows
            if len(r) == len(header) and r[col_t] not in ("nan", "")
        ]
    return []


def mission_zero(recorder_epoch_unix: float, flight_logs: dict[str, Path]) -> dict[str, float]:
    """Per vehicle, mission time 0 on the recorder's ``t`` axis, from its companion's flight log
    (``wall_time - t`` of its mission rows): right whatever start rule the companions use."""
    out = {}
    for vid, path in flight_logs.items():
        zeros = sorted(w - t for w, t in _clock_pairs(path))
        if zeros:
            out[vid] = zeros[len(zeros) // 2] - recorder_epoch_unix
    return out


def companion_clocks(recorder_epoch_unix: float, flight_logs: dict[str, Path]) -> list:
    """Per companion, its mission rows' (recorder seconds, clock offset) for
    :func:`sitl_bridge.px4sitl.timewarp.mission_time`; unreadable logs are left out."""
    import numpy as np

    from sitl_bridge.px4sitl.timewarp import clock_offsets

    out = []
    for path in flight_logs.values():
        pairs = _clock_pairs(path)
        if pairs:
            wall, t = np.array(pairs).T
            out.append(clock_offsets(wall - recorder_epoch_unix, t))
    return out
