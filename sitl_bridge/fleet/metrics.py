"""Scores of a recorded run, the same for ``fleet sim`` and ``fleet sitl``.

Definitions (all over the recorded samples, position errors only, world ENU):
- ``min_separation_m``: smallest centre distance of any pair while both are airborne.
- ``collisions``: pair-events, i.e. times a pair *enters* the region below ``safety_distance_m``.
- ``containment_error_rms_m`` / ``tracking_error_rms_m``: RMS over followers / leaders and over
  samples after ``settle_s`` of the error norm ||e_c|| / ||e||.
- ``iae``: integral over the whole run of the stacked error norm ||[e_leaders, e_c followers]||
  (m s) — the paper's Fig. 13 "IAE norm".
- ``control_effort``: integral over the whole run of the stacked acceleration-command norm
  (m/s^2 * s = m/s), Fig. 13's "control effort norm" integrated.
- ``hull_inside_fraction``: fraction of (follower, sample) pairs after ``settle_s`` whose distance
  to the leaders' convex hull is below ``hull_tolerance_m``.
- ``converge_time_s``: first sample time from which every follower's ||e_c|| stays below
  ``converge_tolerance_m`` to the end of the run (None if it never settles).
- ``safety_intervention_fraction``: fraction of (vehicle, sample) pairs where the safety filter
  changed the command; ``safety_correction_mean_m_s2`` / ``_max_m_s2``: mean over those samples
  and maximum of |a_sent - a_nominal|; ``safety_fallback_samples``: (vehicle, sample) pairs sent
  the filter's infeasibility fallback.
"""

from __future__ import annotations

import numpy as np

from sitl_bridge.fleet.record import FlightRecord

HULL_TOLERANCE_M = 0.05
CONVERGE_TOLERANCE_M = 0.1


def _trapezoid(values: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(t)))


def pair_distances(position: np.ndarray) -> np.ndarray:
    """(T, N, N) centre distances."""
    diff = position[:, :, None, :] - position[:, None, :, :]
    return np.linalg.norm(diff, axis=-1)


HEADLINE = (
    "min_separation_m",
    "collisions",
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "iae",
    "control_effort",
    "hull_inside_fraction",
)
"""The scores a run is summarised by, on the terminal and in the sitl-vs-sim table."""


def separation(record: FlightRecord, safety_m: float, airborne_m: float):
    """-> (min separation, (i, j), time, collision events, per-sample min)."""
    n = len(record.ids)
    d = pair_distances(record.position)
    air = record.position[:, :, 2] > airborne_m
    both = air[:, :, None] & air[:, None, :]
    iu = np.triu_indices(n, 1)
    pairs = np.where(both, d, np.inf)[:, iu[0], iu[1]]  # (T, P)
    if pairs.size == 0:
        return float("inf"), None, None, 0, np.full(record.count, np.inf)
    flat = int(np.argmin(pairs))
    k, p = np.unravel_index(flat, pairs.shape)
    below = pairs < safety_m
    entering = below[1:] & ~below[:-1]
    events = int(entering.sum() + below[0].sum())
    min_sep = float(pairs[k, p])
    who = (record.ids[iu[0][p]], record.ids[iu[1][p]]) if np.isfinite(min_sep) else None
    return min_sep, who, float(record.t[k]), events, pairs.min(axis=1)


def hull_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance of each point (k, 3) to the convex hull of ``vertices`` (m, 3).

    Solved as min ||V^T w - p|| over w >= 0, sum w = 1 by NNLS with the equality as a heavily
    weighted extra row (exact to ~1e-6 m here), so coplanar leaders (a square) work too.
    Imported here: ``scipy.optimize`` costs half a second, which only scoring should pay.
    """
    from scipy.optimize import nnls

    weight = 1e3
    a = np.vstack([vertices.T, weight * np.ones(len(vertices))])
    out = np.empty(len(points))
    for i, p in enumerate(points):
        b = np.concatenate([p, [weight]])
        w, _ = nnls(a, b)
        out[i] = float(np.linalg.norm(vertices.T @ w - p))
    return out


def converge_time(record: FlightRecord, tolerance_m: float = CONVERGE_TOLERANCE_M):
    """First time from which every follower's containment error stays below ``tolerance_m``."""
    followers = ~record.is_leader
    if not followers.any() or record.count == 0:
        return None
    worst = np.linalg.norm(record.error[:, followers, :3], axis=-1).max(axis=1)
    outside = np.flatnonzero(worst >= tolerance_m)
    if len(outside) == 0:
        return float(record.t[0])
    if outside[-1] == record.count - 1:
        return None
    return float(record.t[outside[-1] + 1])


def safety_metrics(record: FlightRecord) -> dict:
    """How often and how hard the safety filter changed commands (zeros when it was off)."""
    hit = record.safety_intervened
    correction = record.safety_correction
    return {
        "safety_intervention_fraction": float(hit.mean()) if hit.size else 0.0,
        "safety_correction_mean_m_s2": float(correction[hit].mean()) if hit.any() else 0.0,
        "safety_correction_max_m_s2": float(correction.max()) if correction.size else 0.0,
        "safety_fallback_samples": int(record.safety_fallback.sum()),
    }


def compute_metrics(
    record: FlightRecord,
    *,
    safety_distance_m: float,
    settle_s: float,
    airborne_m: float,
    hull_every_s: float = 0.2,
    converge_tolerance_m: float = CONVERGE_TOLERANCE_M,
) -> dict:
    rec = record
    leaders = rec.is_leader
    followers = ~leaders
    t = rec.t
    err = np.linalg.norm(rec.error[..., :3], axis=-1)  # (T, N)
    steady = t >= settle_s
    if not steady.any():
        steady = np.ones_like(t, dtype=bool)

    def rms(mask_agents: np.ndarray) -> float:
        if not mask_agents.any():
            return 0.0
        return float(np.sqrt(np.mean(err[steady][:, mask_agents] ** 2)))

    stacked_error = np.linalg.norm(rec.error[..., :3].reshape(len(t), -1), axis=1)
    stacked_command = np.linalg.norm(rec.command[..., :3].reshape(len(t), -1), axis=1)
    min_sep, pair, t_min, events, per_sample = separation(rec, safety_distance_m, airborne_m)
    follower_sep = _follower_separation(rec, followers, safety_distance_m, airborne_m)
    inside = _hull_samples(rec, leaders, steady, hull_every_s)
    wind_speed = np.linalg.norm(rec.wind, axis=-1)
    return {
        "min_separation_m": _finite_or_none(min_sep),
        "min_separation_pair": list(pair) if pair else None,
        "min_separation_t_s": t_min,
        "follower_min_separation_m": _finite_or_none(follower_sep),
        "collisions": events,
        "safety_distance_m": safety_distance_m,
        "containment_error_rms_m": rms(followers),
        "tracking_error_rms_m": rms(leaders),
        "containment_error_max_steady_m": float(err[steady][:, followers].max())
        if followers.any()
        else 0.0,
        "iae": _trapezoid(stacked_error, t),
        "control_effort": _trapezoid(stacked_command, t),
        "error_rms": float(np.sqrt(np.mean(stacked_error[steady] ** 2))),
        "hull_inside_fraction": float(np.mean(inside)) if inside else None,
        "saturated_fraction": float(rec.saturated.mean()),
        # NaN where no flight log covered a sample (fleet sitl): the largest gain any log saw.
        "max_gain": float(np.nanmax(rec.gains)) if np.isfinite(rec.gains).any() else None,
        "max_tilt_deg": float(np.degrees(rec.tilt.max())),
        "max_wind_m_s": float(wind_speed.max()),
        "settle_s": settle_s,
        "converge_time_s": converge_time(rec, converge_tolerance_m),
        **safety_metrics(rec),
        "min_separation_series": per_sample,  # dropped before JSON; kept for plots
    }


def _follower_separation(
    rec: FlightRecord, followers: np.ndarray, safety_distance_m: float, airborne_m: float
) -> float:
    """The smallest separation among the followers alone (inf with fewer than two)."""
    follower_ids = np.flatnonzero(followers)
    if len(follower_ids) <= 1:
        return float("inf")
    fsub = FlightRecord.__new__(FlightRecord)
    fsub.ids = tuple(rec.ids[i] for i in follower_ids)
    fsub.position, fsub.t, fsub.count = rec.position[:, follower_ids], rec.t, rec.count
    return separation(fsub, safety_distance_m, airborne_m)[0]


def _hull_samples(
    rec: FlightRecord, leaders: np.ndarray, steady: np.ndarray, every_s: float
) -> list[bool]:
    """Whether each follower is inside the leaders' hull, every ``every_s`` of the steady part."""
    followers, t = ~leaders, rec.t
    inside: list[bool] = []
    if followers.any() and leaders.sum() >= 1:
        step = max(1, round(every_s / max(t[1] - t[0], 1e-9))) if len(t) > 1 else 1
        for k in np.flatnonzero(steady)[::step]:
            dist = hull_distance(rec.position[k, followers], rec.position[k, leaders])
            inside.extend((dist <= HULL_TOLERANCE_M).tolist())
    return inside


def _finite_or_none(x: float):
    return float(x) if np.isfinite(x) else None
