"""The px4 side of the ``fleet sitl`` harness: refusals, mission time 0, the flight logs.

Kept apart from ``processes.py`` (the harness both autopilots share).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from companion.config import ConfigError, FleetConfig
from companion.settings import StartRule, parse_link_section
from sitl_bridge.px4sitl.fleet import mission_zero
from sitl_bridge.px4sitl.instance import Px4Error, check_fleet, px4_binary

if TYPE_CHECKING:
    from sitl_bridge.fleet.sitl.run import SitlOptions, SitlRun


def check_options(config: FleetConfig, options: SitlOptions) -> None:
    """``--autopilot px4`` refusals, one line each (real time, loopback, PX4's ports)."""
    if options.lockstep:
        raise ConfigError("--autopilot px4 runs in real time only (PX4 SIH keeps its own clock)")
    if options.netns is not None:
        raise ConfigError("--autopilot px4 does not run in network namespaces (--netns)")
    if options.px4_build is None:
        raise ConfigError("--autopilot px4 needs --px4 BUILD_DIR (or PX4_SITL_BUILD)")
    try:
        px4_binary(options.px4_build)
    except Px4Error as exc:
        raise ConfigError(str(exc)) from None
    check_fleet(config)
    if parse_link_section(config).start is StartRule.COMMAND:
        raise ConfigError(
            'link.start: --autopilot px4 has no operator to send "start"; use '
            '"autopilot_clock" or "immediate"'
        )


def live_mission_zero(run: SitlRun, fallback: float) -> float:
    """Mission time 0 on PX4's truth axis: from the companions' flight logs once they have
    mission rows, else each PX4's boot + ``[link] start_at_s`` (the autopilot-clock rule)."""
    recorder = run.px4.recorder if run.px4 is not None else None
    if recorder is None:
        return fallback
    logs = {v: p for v, p in flight_logs(run).items() if v not in run.mission_zeros}
    if logs:  # read a log only until its mission rows start: cheap, it is still short then
        run.mission_zeros.update(mission_zero(recorder.epoch_unix, logs))
    if run.mission_zeros:
        zeros = sorted(run.mission_zeros.values())
        run.mission_zero_s = zeros[len(zeros) // 2]
        return run.mission_zero_s
    boots = [b for b in recorder.boot_offsets().values() if b is not None]
    if not boots:
        return fallback
    return max(boots) + parse_link_section(run.config).start_at_s


def flight_logs(run: SitlRun) -> dict[str, Path]:
    """Each companion's newest step log (not its events file)."""
    out = {}
    for vid, child in run.children.items():
        found = sorted(
            p
            for p in child.flight_log_dir.glob(f"{vid}-*.csv")
            if not p.name.endswith(".events.csv")
        )
        if found:
            out[vid] = found[-1]
    return out
