"""``fleet check``: validate a fleet file and show what every vehicle will compute from it.

Light on imports on purpose: it runs on a companion computer as a systemd pre-start check,
where the simulator's numba and matplotlib need not be installed.
"""

from __future__ import annotations

import numpy as np

from companion.config import FleetConfig, build_graph, build_mission
from companion.config.reader import ConfigError
from sitl_bridge.config import SimulationConfig, load_simulation_config


def check_config(config: FleetConfig) -> tuple[SimulationConfig, list[str]]:
    """Every cross-section check; returns the simulation sections and a printable report."""
    sim = load_simulation_config(config)
    ratio = sim.sim.physics_hz / config.controller.rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"controller.rate_hz: {config.controller.rate_hz:g} Hz must divide "
            f"sim.physics_hz ({sim.sim.physics_hz:g} Hz) evenly"
        )
    lim = config.controller.limits
    if lim.max_acc_down_m_s2 >= 9.81:
        raise ConfigError("controller.limits.max_acc_down_m_s2: must stay below g")
    from companion.bus import parse_mqtt_section
    from companion.mesh.settings import parse_mesh_section
    from companion.recorder_settings import parse_recorder_section
    from companion.safety_settings import parse_safety_section
    from companion.settings import parse_link_section
    from sitl_bridge.fleet.sweep.config import parse_sweep_section

    parse_link_section(config)
    parse_mesh_section(config)
    parse_mqtt_section(config)
    parse_recorder_section(config)
    parse_safety_section(config)
    parse_sweep_section(config)
    graph = build_graph(config)
    mission = build_mission(config)
    return sim, _describe(config, sim, graph, mission)


def _describe(config, sim, graph, mission) -> list[str]:
    c = config.controller
    out = [
        f"fleet {config.fleet.name!r}: {len(config.leaders)} leaders, "
        f"{len(config.followers)} followers, safety distance {config.fleet.safety_distance_m:g} m",
        f"controller {c.kind.value} at {c.rate_hz:g} Hz, lambda {list(c.sliding_lambda)}, "
        f"collision avoidance {'on' if c.collision_avoidance else 'off'}, "
        f"neighbour feed-forward {c.neighbour_feedforward.value}",
        "",
        "vehicles (index = PX4 instance; MAV_SYS_ID = index + 1):",
    ]
    width = max(len(v.id) for v in config.vehicles)
    for v in config.vehicles:
        heard = ",".join(v.neighbours) or "-"
        init = ", ".join(f"{x:g}" for x in v.initial)
        out.append(
            f"  {v.index:>2} {v.id:<{width}} {v.role.value:<8} neighbours {heard:<14} "
            f"initial [{init}]  mavlink {v.mavlink_url}  mesh {v.mesh_address[0]}:"
            f"{v.mesh_address[1]}"
        )
    out += ["", "adjacency (row receives from column):", graph.describe(), ""]
    out += _containment(config, graph)
    out += ["", f"mission {mission.duration_s:g} s:"]
    for seg in config.mission.segments:
        out.append(f"  t = {seg.start_s:>6g} s  {type(seg).__name__.lower()}")
    for f in config.mission.formations:
        out.append(f"  t = {f.start_s:>6g} s  formation {f.name!r} (blend {f.transition_s:g} s)")
    wind = sim.wind
    out.append(
        f"wind: {wind.model.value}"
        + (
            f" from t = {wind.start_s:g} s, {wind.intensity}, from {wind.mean_from_deg:g} deg, "
            f"{'shared field' if wind.shared_field else 'per-vehicle fields'}, seed {wind.seed}"
            if wind.model.value != "none"
            else ""
        )
    )
    out.append(
        f"sim: plant {sim.sim.plant.value}, physics {sim.sim.physics_hz:g} Hz, "
        f"record {sim.sim.record_hz:g} Hz"
    )
    return out


def _containment(config, graph) -> list[str]:
    """The containment weights and, per formation, each follower's point and the closest pair."""
    out: list[str] = []
    w = graph.containment_weights + 0.0  # no "-0.000" in the table
    fids = [graph.ids[i] for i in graph.follower_index]
    lids = [graph.ids[i] for i in graph.leader_index]
    if not len(fids):
        return out
    out.append("containment weights W = -L_N^-1 L_M (rows: followers, sum 1):")
    out.append("        " + " ".join(f"{x:>7}" for x in lids))
    for fid, row in zip(fids, w, strict=True):
        out.append(f"  {fid:<5} " + " ".join(f"{x:7.3f}" for x in row))
    for formation in config.mission.formations:
        offsets = np.array([formation.offsets[lid] for lid in lids])[:, :3]
        targets = w @ offsets
        out.append("")
        out.append(
            f"followers' containment points in formation {formation.name!r} "
            "(relative to the virtual leader):"
        )
        for fid, p in zip(fids, targets, strict=True):
            out.append(f"  {fid:<5} [{p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}] m")
        pts = np.vstack([targets, offsets])
        names = [*fids, *lids]
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
        i, j = np.unravel_index(np.argmin(d), d.shape)
        out.append(f"  closest pair: {names[i]}-{names[j]} {d[i, j]:.3f} m")
    return out
