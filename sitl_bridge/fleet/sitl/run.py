"""The state of one ``fleet sitl`` run: its options, its processes, what it found.

The bottom of the harness: every other module of ``fleet/sitl/`` reads and fills a
:class:`SitlRun`, none of them is imported here.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from companion.config import FleetConfig
from sitl_bridge.bridge.harness import BridgeProcess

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
    """Each companion in its own network namespace, the mesh impaired (netns.py);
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
