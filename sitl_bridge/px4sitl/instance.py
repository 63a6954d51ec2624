"""One real PX4 SITL process (SIH quadrotor) per vehicle: where it runs, how it starts and stops.

PX4's posix startup (``etc/init.d-posix/rcS``) derives everything per-vehicle from the instance
number ``-i k``: MAV_SYS_ID = k + 1, the onboard link sending to 14540 + k and listening on
14580 + k, the GCS link on 18570 + k, SIH's ground truth from 19450 + k to 19410 + k. The home
comes from PX4_HOME_LAT / LON / ALT (rcS sets SIH_LOC_*), parameters from PX4_PARAM_<NAME>.
Each instance gets its own working directory (``-w``): its parameters.bson, dataman and logs, so
two runs never share state. ``/tmp/px4_lock-k`` is PX4's own per-instance lock.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

from companion.config import ConfigError, FleetConfig
from companion.frames import enu_to_geodetic

SIH_MODEL = "sihsim_quadx"
"""PX4's SIH quadrotor airframe (10040): 1 kg, 4 x 5 N rotors, linear drag 1 N/(m/s)."""
PORT_BASES = {
    "onboard_local": 14580,
    "onboard_remote": 14540,
    "gcs_local": 18570,
    "payload_local": 14280,
    "gimbal_local": 13030,
    "sih_local": 19450,
    "truth": 19410,
}
"""PX4 SITL's per-instance UDP ports (``px4-rc.mavlink``), base + instance."""
MAX_INSTANCES = 10
"""rcS sends every instance above 9 to the same companion port 14549."""


class Px4Error(Exception):
    """A PX4 instance cannot be started or did not come up: one line for the user."""


def px4_binary(build_dir: Path) -> Path:
    """``BUILD_DIR/bin/px4``, checked, with its ``etc`` next to it; one-line errors."""
    build = Path(build_dir).expanduser()
    binary = build / "bin" / "px4"
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise Px4Error(
            f"--px4 {build_dir}: no executable bin/px4 there (build PX4 SITL with "
            "../shared/tools/build_px4.sh SRC REPOS; BUILD_DIR is SRC/build/px4_sitl_default)"
        )
    if not (build / "etc" / "init.d-posix" / "rcS").is_file():
        raise Px4Error(f"--px4 {build_dir}: etc/init.d-posix/rcS is missing (incomplete build)")
    return binary


def home_of(config: FleetConfig, index: int) -> tuple[float, float, float]:
    """(lat, lon, alt) of vehicle ``index``'s start in the fleet's geodetic frame."""
    v = config.vehicles[index]
    lat, lon, alt = enu_to_geodetic(config.fleet.origin, v.initial[:3])
    return float(lat), float(lon), float(alt)


def instance_ports(index: int) -> dict[str, int]:
    """The UDP ports PX4 instance ``index`` binds or sends to (all on 127.0.0.1)."""
    return {name: base + index for name, base in PORT_BASES.items()}


@dataclass
class Px4Instance:
    """A PX4 process for one vehicle; :meth:`stop` is idempotent and kills the whole group."""

    vehicle: str
    index: int
    """Position in the fleet file: MAV_SYS_ID = index + 1."""
    instance: int
    """PX4's ``-i``: its ports are base + instance (the index unless the fleet file moves it)."""
    workdir: Path
    log: Path
    proc: subprocess.Popen | None = None

    def start(self, binary: Path, home: tuple[float, float, float], params: dict) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        env = {
            **os.environ,
            "PX4_SIM_MODEL": SIH_MODEL,
            "PX4_SIMULATOR": "sihsim",
            "PX4_HOME_LAT": f"{home[0]:.9f}",
            "PX4_HOME_LON": f"{home[1]:.9f}",
            "PX4_HOME_ALT": f"{home[2]:.3f}",
        }
        for name, value in params.items():
            env[f"PX4_PARAM_{name}"] = _param_text(value)
        env["PX4_PARAM_MAV_SYS_ID"] = str(self.index + 1)  # rcS would set instance + 1
        etc = binary.parent.parent / "etc"
        args = [str(binary), "-i", str(self.instance), "-d", "-w", str(self.workdir), str(etc)]
        with self.log.open("w") as fh:
            self.proc = subprocess.Popen(
                args,
                cwd=self.workdir,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, signum: int) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signum)  # type: ignore[union-attr]

    def stop(self, grace_s: float = 10.0) -> int | None:
        """SIGTERM (PX4 shuts its modules down), SIGKILL after ``grace_s``; the exit code."""
        proc = self.proc
        if proc is None:
            return None
        self.signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(grace_s)
        # the rcS shell and px4-* clients share the group: nothing of it may outlive the run
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5.0)
        return proc.returncode

    def log_tail(self, lines: int = 3) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return " | ".join(line.strip() for line in text[-lines:] if line.strip())


def _param_text(value) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e9:
        return repr(value)
    return str(value)


def instances_of(config: FleetConfig) -> dict[str, int]:
    """PX4 instance of each vehicle, from the port its companion listens on (14540 + instance);
    by default (``mavlink`` unset) that is the vehicle's index. One-line errors otherwise."""
    n = len(config.vehicles)
    if n > MAX_INSTANCES:
        raise ConfigError(
            f"--autopilot px4: {n} vehicles, but PX4 SITL gives at most {MAX_INSTANCES} "
            "instances distinct companion ports (14540-14549)"
        )
    out: dict[str, int] = {}
    for v in config.vehicles:
        scheme, _, rest = v.mavlink_url.partition(":")
        host, _, port = rest.rpartition(":")
        k = int(port) - PORT_BASES["onboard_remote"] if port.isdigit() else -1
        if scheme not in ("udpin", "udp") or not 0 <= k < MAX_INSTANCES:
            raise ConfigError(
                f"vehicle {v.id}: mavlink {v.mavlink_url!r}: a PX4 SITL instance k sends to "
                f"UDP 14540+k (k < {MAX_INSTANCES}): use udpin:0.0.0.0:{14540 + v.index} "
                "(or leave mavlink unset)"
            )
        if host not in ("0.0.0.0", "127.0.0.1", "localhost", ""):
            raise ConfigError(f"vehicle {v.id}: PX4 SITL sends to 127.0.0.1, not {host}")
        if k in out.values():
            raise ConfigError(f"vehicle {v.id}: PX4 instance {k} (port {port}) is used twice")
        out[v.id] = k
    return out


def check_fleet(config: FleetConfig) -> None:
    """Refuse fleets PX4's port convention cannot serve (see :func:`instances_of`)."""
    instances_of(config)
