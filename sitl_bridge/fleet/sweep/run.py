"""One run of a sweep, as a Dask task: fleet-file text in, a small dict of scores out.

Workers get the file's text, not its path, so a cluster needs no shared disk; they parse it the
way ``fleet sim`` reads the saved file, which is what makes every run replayable bit for bit.
"""

from __future__ import annotations

import tomllib

from companion.config import parse_fleet_config
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.metrics import converge_time
from sitl_bridge.fleet.rundir import score
from sitl_bridge.fleet.sim import RunOptions, simulate

KEPT = (
    "min_separation_m",
    "follower_min_separation_m",
    "collisions",
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "iae",
    "control_effort",
    "converge_time_s",
    "safety_intervention_fraction",
    "safety_correction_mean_m_s2",
    "safety_correction_max_m_s2",
    "safety_fallback_samples",
    "saturated_fraction",
)


def run_one(text: str, duration_s: float, converge_tolerance_m: float) -> dict:
    """Fly one saved fleet file for ``duration_s``; never raises (errors come back as text)."""
    try:
        config = parse_fleet_config(tomllib.loads(text))
        sim = load_simulation_config(config)
        run = simulate(config, sim, RunOptions(duration_s=duration_s))
        metrics = score(run.record, config, sim.sim.settle_s, sim.sim.airborne_altitude_m)
        out = {key: metrics[key] for key in KEPT}
        out["converge_time_s"] = converge_time(run.record, converge_tolerance_m)
        out["wall_time_s"] = run.wall_time_s
        return out
    except Exception as exc:  # a bad draw must not take the sweep down; it is reported
        return {"error": f"{type(exc).__name__}: {exc}"}
