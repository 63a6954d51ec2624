"""Score a ``fleet sitl`` run and set it beside ``fleet sim`` on the same fleet file.

The SITL metrics are computed from the bridge's ground truth with the same definitions as the
in-process runner (``sitl_bridge/fleet/metrics.py``); the table of both says how far the real
processes (UDP, the emulated PX4's streams and modes, one control step of mesh delay, the
companions' own clocks) move the numbers from the idealised loop.
"""

from __future__ import annotations

import json
import math

import numpy as np

from companion.safety_settings import parse_safety_section
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.ground_truth import load_bridge_states, merge_flight_logs, record_from_truth
from sitl_bridge.fleet.metrics import HEADLINE, separation
from sitl_bridge.fleet.rundir import _fmt, _jsonable, score, write_run
from sitl_bridge.fleet.sim import RunOptions, simulate
from sitl_bridge.fleet.sitl.px4 import flight_logs as _flight_logs
from sitl_bridge.fleet.sitl.run import EXIT_OK, EXIT_PROCESS, EXIT_SAFETY, SitlRun
from sitl_bridge.fleet.sitl.start import mission_offset_s

COMPARED = (*HEADLINE, "max_gain")


SURVIVOR_KEYS = (
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "containment_error_max_steady_m",
    "iae",
    "hull_inside_fraction",
    "follower_min_separation_m",
)


def score_run(run: SitlRun, compare_with_sim: bool = True) -> tuple[dict, int]:
    """Write the run directory; returns (metrics, exit status)."""
    config, out = run.config, run.options.out
    sim = load_simulation_config(config)
    px4 = run.options.autopilot == "px4"
    flight_logs = _flight_logs(run)
    record = _truth_record(run, flight_logs, px4)
    # Errors are scored over the mission (as fleet sim does); separation over the whole flight,
    # landing included, since that is where a real fleet can still touch.
    flight = record.select(record.t >= -1.0)
    record = record.select((record.t >= 0.0) & (record.t <= config.mission.duration_s))
    if record.count < 2:
        raise ValueError(
            "the ground truth holds no sample of the mission with every vehicle in it "
            f"(logs in {out / 'logs'})"
        )
    metrics = score(record, config, sim.sim.settle_s, sim.sim.airborne_altitude_m)
    _whole_flight_separation(metrics, flight, config, sim)
    completed = flight.t[-1] >= config.mission.duration_s - 1.0 if flight.count else False
    if not completed:
        run.failures.append(
            f"mission not completed: ground truth ends at t = "
            f"{record.t[-1] if record.count else float('nan'):.1f} s"
        )
    details = _details(run, sim, record, px4)
    if run.netns is not None:
        from sitl_bridge.fleet.sitl.netns import mesh_observed

        mesh = mesh_observed(config.ids, flight_logs, config.mission.duration_s)
        details["impairment"] = {**run.netns, "mesh": mesh}
    if compare_with_sim:
        reference = simulate(config, sim, RunOptions())
        ref = score(reference.record, config, sim.sim.settle_s, sim.sim.airborne_altitude_m)
        ref.pop("min_separation_series", None)
        details["fleet_sim"] = {k: ref[k] for k in COMPARED}
    written = write_run(out, config, record, metrics, title="fleet sitl", details=details)
    if compare_with_sim:
        with (out / "report.md").open("a") as fh:
            fh.write(_comparison_table(written))
    if run.netns is not None:
        from sitl_bridge.fleet.sitl.netns import report_section

        with (out / "report.md").open("a") as fh:
            fh.write(report_section(details["impairment"]))
    collided = written["collisions"] > 0
    if collided:
        run.failures.append(
            f"{written['collisions']} pair-event(s) below {config.fleet.safety_distance_m:g} m"
        )
    written["failures"] = list(run.failures)
    # write_run wrote the failures known before scoring; the collision verdict joins them
    (out / "metrics.json").write_text(json.dumps(_jsonable(written), indent=2) + "\n")
    with (out / "report.md").open("a") as fh:
        fh.write(_failures_section(run.failures))
    return written, exit_status(run, collided)


def _truth_record(run: SitlRun, flight_logs, px4: bool):
    """The ground truth on the mission's time axis, with what the companions logged merged in."""
    config = run.config
    truth = load_bridge_states(run.truth_path, config.ids)
    if px4:
        _px4_mission_zero(run, flight_logs)
        truth, offset = _px4_truth_on_mission_time(run, truth, flight_logs), 0.0
    else:
        offset = run.mission_offset_s
        if offset is None or not math.isfinite(offset):
            offset = mission_offset_s(config) or 0.0
    record = record_from_truth(config, truth, offset)
    # PX4 reports no offboard setpoint in its ground truth: the command is what each companion
    # logged it sent
    merge_flight_logs(record, flight_logs, commands=px4)
    return record


def _whole_flight_separation(metrics: dict, flight, config, sim) -> None:
    min_sep, pair, t_min, events, _ = separation(
        flight, config.fleet.safety_distance_m, sim.sim.airborne_altitude_m
    )
    if np.isfinite(min_sep):
        metrics.update(
            min_separation_m=float(min_sep),
            min_separation_pair=list(pair or ()),
            min_separation_t_s=t_min,
            collisions=events,
        )


def _details(run: SitlRun, sim, record, px4: bool) -> dict:
    """metrics.json's run details: clock, plant, law, failures, heights, the survivors' score."""
    config = run.config
    details = {
        "sim_time_s": float(record.t[-1] - record.t[0]) if record.count else 0.0,
        "wall_time_s": run.wall_s,
        "real_time_factor": (float(record.t[-1] - record.t[0]) / run.wall_s)
        if run.wall_s
        else None,
        "clock": "lockstep" if run.options.lockstep else "realtime",
        "plant": "px4_sih" if px4 else "six_dof",
        "autopilot": run.options.autopilot,
        "controller": config.controller.kind.value,
        "collision_avoidance": config.controller.collision_avoidance,
        "safety_filter": parse_safety_section(config).filter.value,
        "vehicles": len(config.vehicles),
        "failures": list(run.failures),
    }
    details.update(height_band(record, config))
    if px4:
        details["mission_zero_s"] = dict(run.mission_zeros)
    lost = {c.vehicle for c in run.children.values() if c.killed_at is not None}
    if lost and len(lost) < len(config.vehicles):
        # The fleet's own score: a lost vehicle's autopilot flies its failsafe, not the mission,
        # so its errors say nothing about how the others kept the formation around it.
        rest = score(record.without(lost), config, sim.sim.settle_s, sim.sim.airborne_altitude_m)
        details["without_lost"] = {
            "vehicles_excluded": sorted(lost),
            **{k: rest[k] for k in SURVIVOR_KEYS},
        }
    return details


def height_band(record, config) -> dict:
    """The mission's height band (lowest to highest desired height of any vehicle after the
    take-off segment) and how far outside it any vehicle flew then, metres."""
    from companion.control.mission import Takeoff

    after = max(
        (s.start_s + s.duration_s for s in config.mission.segments if isinstance(s, Takeoff)),
        default=0.0,
    )
    keep = record.t >= after
    if not keep.any():
        return {}
    want, z = record.desired[keep][..., 2], record.position[keep][..., 2]
    lo, hi = float(np.nanmin(want)), float(np.nanmax(want))
    excess = np.maximum(lo - z, z - hi).max(axis=0)
    return {
        "height_band_m": [lo, hi],
        "height_band_excess_m": float(max(0.0, excess.max())),
        "height_band_excess_by_vehicle_m": {
            vid: float(max(0.0, e)) for vid, e in zip(record.ids, excess, strict=True)
        },
    }


def _px4_mission_zero(run: SitlRun, flight_logs) -> float:
    """Mission time 0 on PX4's truth axis: the median of the companions' (their flight logs)."""
    from sitl_bridge.px4sitl.fleet import mission_zero

    recorder = run.px4.recorder if run.px4 is not None else None
    zeros = mission_zero(recorder.epoch_unix, flight_logs) if recorder is not None else {}
    if not zeros:
        raise ValueError("no companion logged a mission time: nothing to score")
    run.mission_zeros = zeros
    values = sorted(zeros.values())
    run.mission_zero_s = values[len(values) // 2]
    return run.mission_zero_s


def _px4_truth_on_mission_time(run: SitlRun, truth: dict, flight_logs) -> dict:
    """SIH's truth resampled onto mission time through the companions' clocks
    (:mod:`sitl_bridge.px4sitl.timewarp`): PX4's clock, which SIH steps on, drifts from the
    host's."""
    from sitl_bridge.px4sitl.fleet import companion_clocks
    from sitl_bridge.px4sitl.timewarp import mission_time, resample
    from sitl_bridge.px4sitl.truth import GRID_S

    clocks = companion_clocks(run.px4.recorder.epoch_unix, flight_logs)  # type: ignore[union-attr]
    return resample(truth, mission_time(truth["t"], clocks), GRID_S)


def exit_status(run: SitlRun, collided: bool) -> int:
    """1 when a safety criterion failed (a pair too close, a vehicle lost, the mission not
    completed), else 3 when a process failed (a companion crashed, the bridge died), else 0.
    A collision outranks a crash: it is the verdict the run exists for."""
    if collided:
        return EXIT_SAFETY
    if run.process_failures or any(f.startswith("netns") for f in run.failures):
        return EXIT_PROCESS
    return EXIT_SAFETY if run.failures else EXIT_OK


def _failures_section(failures: list[str]) -> str:
    lines = ["", "## Failures", ""]
    lines += [f"- {f}" for f in failures] if failures else ["None: every criterion held."]
    return "\n".join(lines) + "\n"


def _comparison_table(m: dict) -> str:
    ref = m.get("fleet_sim", {})
    lines = [
        "",
        "## fleet sitl vs fleet sim (same fleet file)",
        "",
        "| metric | fleet sitl | fleet sim |",
        "| --- | --- | --- |",
    ]
    for key in COMPARED:
        lines.append(f"| `{key}` | {_fmt(m.get(key))} | {_fmt(ref.get(key))} |")
    lines.append("")
    return "\n".join(lines)
