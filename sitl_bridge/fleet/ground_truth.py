"""Rebuild a :class:`FlightRecord` from the bridge's ``states.csv`` and the flight logs.

``fleet sitl`` scores what physically happened, not what the companions believed: positions,
velocities, commands and wind come from the bridge's ground truth; desired states and errors
are recomputed from the mission and the graph exactly as the control law defines them (leaders
against xi_0 + h_j, followers against W times the leaders' *actual* positions); adaptive gains
and sliding variables, which only a companion knows, come from its flight log when present.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from companion.config import FleetConfig, build_graph, build_mission
from companion.control.formation_containment import FormationContainmentController
from sitl_bridge.fleet.record import FlightRecord

_ENU = ("x", "y", "z")


def load_bridge_states(path: Path, ids: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns of ``states.csv`` as arrays shaped (T, N), samples where every vehicle has a row."""
    rows: dict[str, dict[str, list[str]]] = {}
    order: list[str] = []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        for row in reader:
            t = row["t"]
            if t not in rows:
                rows[t] = {}
                order.append(t)
            rows[t][row["vehicle"]] = row
    complete = [t for t in order if all(v in rows[t] for v in ids)]
    if not complete:
        raise ValueError(f"{path}: no sample holds every vehicle of the fleet")
    columns = list(next(iter(rows[complete[0]].values())).keys())
    out: dict[str, np.ndarray] = {"t": np.array([float(t) for t in complete])}
    for name in columns:
        if name in ("t", "vehicle", "role", "mode"):
            continue
        out[name] = np.array([[_float(rows[t][v][name]) for v in ids] for t in complete])
    out["mode"] = np.array([[rows[t][v].get("mode", "") for v in ids] for t in complete])
    return out


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def record_from_truth(
    config: FleetConfig, truth: dict[str, np.ndarray], mission_offset_s: float
) -> FlightRecord:
    """FlightRecord in mission time (bridge time minus ``mission_offset_s``)."""
    ids = config.ids
    n = len(ids)
    t = truth["t"] - mission_offset_s
    rec = FlightRecord(ids, tuple(v.role.value for v in config.vehicles), len(t))
    rec.count = len(t)
    rec.t[:] = t
    rec.position[...] = np.stack([truth[k] for k in _ENU], axis=-1)
    rec.velocity[...] = np.stack([truth["v" + k] for k in _ENU], axis=-1)
    rec.yaw[...] = truth["yaw"]
    rec.command[..., :3] = np.nan_to_num(
        np.stack([truth["ax_cmd"], truth["ay_cmd"], truth["az_cmd"]], axis=-1)
    )
    rec.yaw_rate_command[...] = np.nan_to_num(truth["yaw_rate_cmd"])
    rec.wind[...] = np.stack([truth["wind_x"], truth["wind_y"], truth["wind_z"]], axis=-1)
    rec.tilt[...] = truth["tilt"]
    rec.gains[...] = np.nan
    rec.sigma[...] = np.nan

    graph, mission = build_graph(config), build_mission(config)
    law = FormationContainmentController(graph, mission, config.controller)
    leaders, followers = graph.leader_index, graph.follower_index
    xi = np.zeros((n, 4))
    xi_dot = np.zeros((n, 4))
    for k in range(len(t)):
        xi[:, :3], xi[:, 3] = rec.position[k], rec.yaw[k]
        xi_dot[:, :3] = rec.velocity[k]
        if len(leaders):
            ref = mission.leader_references(max(t[k], 0.0)).position
            rec.desired[k, leaders] = ref
            rec.error[k, leaders] = ref - xi[leaders]
        if len(followers):
            desired, e_c, _ = law.containment(xi, xi_dot)
            rec.desired[k, followers] = desired
            rec.error[k, followers] = e_c
    return rec


def merge_flight_logs(record: FlightRecord, logs: dict[str, Path], commands: bool = False) -> None:
    """Fill gains, sigma and the safety filter's verdicts from each flight log (nearest time);
    with ``commands``, also the acceleration command (when the truth does not carry it)."""
    from companion.recorder import read_flight_log

    for i, vid in enumerate(record.ids):
        path = logs.get(vid)
        if path is None or not path.exists():
            continue
        header, raw = read_flight_log(path)
        col = {name: k for k, name in enumerate(header)}
        rows = [r for r in raw if len(r) == len(header) and np.isfinite(_float(r[col["t"]]))]
        if not rows:
            continue
        axes = ("x", "y", "z", "yaw")
        lt = np.array([_float(r[col["t"]]) for r in rows])
        gains = np.array([[_float(r[col[f"k_{a}"]]) for a in axes] for r in rows])
        sigma = np.array([[_float(r[col[f"sigma_{a}"]]) for a in axes] for r in rows])
        idx = np.clip(np.searchsorted(lt, record.t), 0, len(lt) - 1)
        record.gains[:, i] = gains[idx]
        if commands:
            cmd = np.array([[_float(r[col[f"cmd_a{a}"]]) for a in "xyz"] for r in rows])
            covered = (record.t >= lt[0]) & (record.t <= lt[-1])
            record.command[covered, i, :3] = np.nan_to_num(cmd[idx[covered]])
        record.sigma[:, i] = sigma[idx]
        if "safety_correction" in col:
            correction = np.array([_float(r[col["safety_correction"]]) for r in rows])
            flags = {
                name: np.array([_float(r[col[name]]) > 0.5 for r in rows])
                for name in ("safety_intervened", "safety_fallback")
            }
            record.safety_correction[:, i] = np.nan_to_num(correction[idx])
            record.safety_intervened[:, i] = flags["safety_intervened"][idx]
            record.safety_fallback[:, i] = flags["safety_fallback"][idx]
