"""Per-arm statistics of a sweep: collision rates with exact intervals, quantiles, paired costs.

``collision_rate_ci95`` is the Clopper-Pearson (exact binomial) interval: it stays meaningful at
zero collisions, where the Wald interval collapses to [0, 0]; its upper end for 0 of n is
1 - 0.025^(1/n) (0.0037 for n = 1000), the honest "at most this often" of a clean sweep.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import beta

QUANTILES = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p50": 0.5, "p95": 0.95, "max": 1.0}


def clopper_pearson(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval for a rate."""
    if trials <= 0:
        return (0.0, 1.0)
    tail = (1.0 - level) / 2.0
    lo = 0.0 if successes == 0 else float(beta.ppf(tail, successes, trials - successes + 1))
    hi = (
        1.0 if successes == trials else float(beta.ppf(1 - tail, successes + 1, trials - successes))
    )
    return (lo, hi)


def quantiles(values) -> dict:
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if x.size == 0:
        return {name: None for name in QUANTILES}
    return {name: float(np.quantile(x, q)) for name, q in QUANTILES.items()}


def _spread(values) -> dict:
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if x.size == 0:
        return {"mean": None, "p50": None, "p95": None}
    return {
        "mean": float(x.mean()),
        "p50": float(np.quantile(x, 0.5)),
        "p95": float(np.quantile(x, 0.95)),
    }


def arm_summary(results: list[dict], safety_distance_m: float) -> dict:
    """Aggregate of one arm's runs (errors excluded and counted)."""
    ok = [r for r in results if "error" not in r]
    sep = [r["min_separation_m"] for r in ok]
    collided = sum(1 for s in sep if s is not None and s < safety_distance_m)
    n = len(ok)
    converge = [r["converge_time_s"] for r in ok]
    return {
        "runs": n,
        "errors": len(results) - n,
        "collisions": collided,
        "collision_rate": collided / n if n else None,
        "collision_rate_ci95": list(clopper_pearson(collided, n)),
        "pair_events": int(sum(r["collisions"] for r in ok)),
        "min_separation_m": quantiles(sep),
        "containment_error_rms_m": _spread(r["containment_error_rms_m"] for r in ok),
        "tracking_error_rms_m": _spread(r["tracking_error_rms_m"] for r in ok),
        "iae": _spread(r["iae"] for r in ok),
        "converge_time_s": {**_spread(converge), "never": sum(1 for c in converge if c is None)},
        "safety_intervention_fraction": _spread(r["safety_intervention_fraction"] for r in ok),
        "safety_correction_mean_m_s2": _spread(
            r["safety_correction_mean_m_s2"] for r in ok if r["safety_intervention_fraction"] > 0
        ),
        "safety_fallback_runs": sum(1 for r in ok if r["safety_fallback_samples"] > 0),
    }


def paired_costs(by_draw: dict[int, dict[str, dict]], arm: str, baseline: str) -> dict:
    """What ``arm`` costs against ``baseline`` on the same draws (arm minus baseline)."""
    pairs = [
        (runs[arm], runs[baseline])
        for runs in by_draw.values()
        if arm in runs
        and baseline in runs
        and "error" not in runs[arm]
        and "error" not in runs[baseline]
    ]
    out = {"draws": len(pairs)}
    for key in ("iae", "containment_error_rms_m", "tracking_error_rms_m"):
        diff = [a[key] - b[key] for a, b in pairs]
        out[key] = _spread(diff)
        base = [b[key] for _, b in pairs]
        mean_base = float(np.mean(base)) if base else 0.0
        out[key]["relative_mean"] = out[key]["mean"] / mean_base if mean_base and diff else None
    return out
