"""The PNG figures of a run directory, one function per figure (paper figure noted).

Uses matplotlib's non-interactive Agg backend so runs work on a headless companion or CI box.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sitl_bridge.fleet.record import FlightRecord

LEADER_COLOURS = ["#1f4e9c", "#2f7fd8", "#5aa5e8", "#8cc4f0", "#0b2f66", "#4a6fa5"]
FOLLOWER_COLOURS = ["#c0392b", "#e67e22", "#27ae60", "#8e44ad", "#d35400", "#16a085"]


def _colour(record: FlightRecord, i: int) -> str:
    same_role = [k for k in range(len(record.ids)) if record.roles[k] == record.roles[i]]
    palette = LEADER_COLOURS if record.roles[i] == "leader" else FOLLOWER_COLOURS
    return palette[same_role.index(i) % len(palette)]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectories_3d(record: FlightRecord, path: Path) -> Path:
    """Paper Fig. 5: the fleet's 3D paths."""
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    for i, vid in enumerate(record.ids):
        p = record.position[:, i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=_colour(record, i), lw=0.9, label=vid)
        ax.scatter(*p[0], color=_colour(record, i), s=12, marker="o")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title("Fleet trajectories")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    return _save(fig, path)


def trajectories_views(record: FlightRecord, path: Path) -> Path:
    """Paper Fig. 6: top and front views."""
    fig, (top, front) = plt.subplots(1, 2, figsize=(12, 5))
    for i, vid in enumerate(record.ids):
        p = record.position[:, i]
        c = _colour(record, i)
        top.plot(p[:, 0], p[:, 1], color=c, lw=0.8, label=vid)
        front.plot(p[:, 0], p[:, 2], color=c, lw=0.8)
    top.set(xlabel="x east [m]", ylabel="y north [m]", title="Top view", aspect="equal")
    front.set(xlabel="x east [m]", ylabel="z up [m]", title="Front view")
    top.legend(fontsize=7, ncol=2)
    for a in (top, front):
        a.grid(alpha=0.3)
    return _save(fig, path)


def convergence(
    record: FlightRecord, path: Path, window_s: float = 5.0, safety_m: float | None = None
) -> Path:
    """Paper Figs. 8/9: the first seconds, top view and 3D, where crossings happen."""
    mask = record.t <= window_s
    fig = plt.figure(figsize=(12, 5))
    top = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    for i, vid in enumerate(record.ids):
        p = record.position[mask, i]
        c = _colour(record, i)
        top.plot(p[:, 0], p[:, 1], color=c, lw=1.2, label=vid)
        top.scatter(p[0, 0], p[0, 1], color=c, s=14)
        top.scatter(p[-1, 0], p[-1, 1], color=c, s=30, marker="x")
        if safety_m and record.roles[i] == "follower":
            top.add_patch(
                plt.Circle((p[-1, 0], p[-1, 1]), safety_m / 2, color=c, fill=False, lw=0.6, ls=":")
            )
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=1.2)
    top.set(
        xlabel="x east [m]",
        ylabel="y north [m]",
        aspect="equal",
        title=f"Convergence, first {window_s:g} s (top)",
    )
    top.grid(alpha=0.3)
    top.legend(fontsize=7, ncol=2)
    ax3.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Convergence (3D)")
    return _save(fig, path)


def error_norms(record: FlightRecord, path: Path) -> Path:
    """Paper Figs. 10 (top) and 12: containment and tracking error norms."""
    err = np.linalg.norm(record.error[..., :3], axis=-1)
    fig, (fa, la) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for i, vid in enumerate(record.ids):
        a = la if record.roles[i] == "leader" else fa
        a.plot(record.t, err[:, i], color=_colour(record, i), lw=0.8, label=vid)
    fa.set(ylabel="||e_c|| [m]", title="Followers: containment error")
    la.set(ylabel="||e|| [m]", xlabel="t [s]", title="Leaders: formation tracking error")
    for a in (fa, la):
        a.set_yscale("symlog", linthresh=0.01)
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=4)
    return _save(fig, path)


def control_norms(record: FlightRecord, path: Path) -> Path:
    """Paper Fig. 10 (bottom): acceleration command norms."""
    u = np.linalg.norm(record.command[..., :3], axis=-1)
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for i, vid in enumerate(record.ids):
        ax.plot(record.t, u[:, i], color=_colour(record, i), lw=0.7, label=vid)
    ax.set(xlabel="t [s]", ylabel="||a_cmd|| [m/s^2]", title="Control input norm")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    return _save(fig, path)


def adaptive_gains(record: FlightRecord, path: Path) -> Path:
    """Paper Fig. 11: the adaptive gains K per axis."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    for k, name in enumerate(("x", "y", "z", "yaw")):
        for i, vid in enumerate(record.ids):
            axes[k].plot(
                record.t, record.gains[:, i, k], color=_colour(record, i), lw=0.7, label=vid
            )
        axes[k].set_ylabel(f"K_{name}")
        axes[k].grid(alpha=0.3)
    axes[0].set_title("Adaptive gains")
    axes[0].legend(fontsize=7, ncol=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def wind_profile(record: FlightRecord, path: Path) -> Path:
    """Paper Fig. 7: the wind each vehicle met."""
    speed = np.linalg.norm(record.wind, axis=-1)
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for i, vid in enumerate(record.ids):
        a.plot(record.t, speed[:, i], color=_colour(record, i), lw=0.6, label=vid)
    for k, name in enumerate(("east", "north", "up")):
        b.plot(record.t, record.wind[:, 0, k], lw=0.7, label=f"{record.ids[0]} {name}")
    a.set(ylabel="|wind| [m/s]", title="Wind at each vehicle")
    b.set(ylabel="wind [m/s]", xlabel="t [s]")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
    return _save(fig, path)


def separation_plot(t: np.ndarray, min_pair: np.ndarray, safety_m: float, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 3))
    ax.plot(t, np.where(np.isfinite(min_pair), min_pair, np.nan), lw=0.8, label="closest pair")
    ax.axhline(safety_m, color="red", ls="--", lw=0.8, label="safety distance")
    ax.set(xlabel="t [s]", ylabel="distance [m]", title="Minimum separation (airborne pairs)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def comparison(series: dict[str, dict[str, np.ndarray]], path: Path) -> Path:
    """Paper Fig. 13: error norm, control-effort norm and IAE of each controller over time."""
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for name, s in series.items():
        axes[0].plot(s["t"], s["error"], lw=0.8, label=name.upper())
        axes[1].plot(s["t"], s["control"], lw=0.8, label=name.upper())
        axes[2].plot(s["t"], s["iae"], lw=1.0, label=name.upper())
    axes[0].set(ylabel="||e|| [m]", title="Controllers on the same scenario and seed")
    axes[0].set_yscale("log")
    axes[1].set(ylabel="||u|| [m/s^2]")
    axes[2].set(ylabel="IAE [m s]", xlabel="t [s]")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path)


def safety_interventions(record: FlightRecord, path: Path) -> Path:
    """How hard the safety filter corrected each vehicle's command over the run."""
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for i, vid in enumerate(record.ids):
        ax.plot(
            record.t, record.safety_correction[:, i], color=_colour(record, i), lw=0.7, label=vid
        )
    fallback = record.safety_fallback.any(axis=1)
    if fallback.any():
        ax.scatter(record.t[fallback], np.zeros(fallback.sum()), color="red", s=8, label="fallback")
    ax.set(xlabel="t [s]", ylabel="|a_sent - a_nom| [m/s^2]", title="Safety filter corrections")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=5)
    return _save(fig, path)


def sweep_separation_histograms(
    separations: dict[str, list[float]], safety_m: float, path: Path
) -> Path:
    """One histogram of per-run minimum separation per arm, the safety distance marked."""
    arms = list(separations)
    fig, axes = plt.subplots(len(arms), 1, figsize=(9, 2.4 * len(arms)), sharex=True)
    axes = np.atleast_1d(axes)
    values = [v for vs in separations.values() for v in vs if v is not None]
    top = max(values) if values else 1.0
    bins = np.linspace(0.0, max(top, 1.5 * safety_m), 60)
    for ax, arm in zip(axes, arms, strict=True):
        x = np.array([v for v in separations[arm] if v is not None])
        below = int((x < safety_m).sum())
        ax.hist(x, bins=bins, color="#2f7fd8" if below == 0 else "#c0392b", alpha=0.85)
        ax.axvline(safety_m, color="red", ls="--", lw=0.9)
        ax.set(ylabel="runs", title=f"{arm}: {below} of {len(x)} runs below {safety_m:g} m")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("minimum separation of the run [m]")
    return _save(fig, path)


def sweep_error_vs_intervention(points: list[tuple[float, float, float]], path: Path) -> Path:
    """Filtered runs: intervention fraction vs containment error and vs the IAE it cost."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if points:
        x, err, cost = (np.array(c) for c in zip(*points, strict=True))
        a.scatter(100 * x, err, s=6, alpha=0.6)
        b.scatter(100 * x, cost, s=6, alpha=0.6)
    a.set(xlabel="interventions [% of vehicle-samples]", ylabel="containment error RMS [m]")
    b.set(xlabel="interventions [% of vehicle-samples]", ylabel="IAE filtered - expanded [m s]")
    a.set_title("Filtered arm: error vs intervention")
    b.set_title("Cost of the filter on the same draw")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    return _save(fig, path)
