"""What a trial scores: the mean IAE over its scenarios, under two constraints.

Optuna's convention (``Trial.set_constraint``): a constraint value <= 0 is met. ``separation``
is gamma minus the smallest centre distance any pair reached in any scenario (met when every
pair kept gamma, the fleet's ``safety_distance_m``); ``saturation`` is the largest share of
(vehicle, sample) pairs whose command hit a limit in any scenario, minus the stated share. A
scenario that failed to run makes the whole trial fail (Optuna state FAIL): a gain set that
crashes a run is not a candidate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CONSTRAINTS = ("separation", "saturation")


@dataclass(frozen=True)
class Limits:
    """The constraints every trial is held to."""

    safety_distance_m: float
    """gamma: no pair may come closer, in any scenario, m."""
    max_saturation: float
    """Largest share of (vehicle, sample) pairs whose command may be at a limit, per scenario."""


def score(names: list[str], results: list[dict], limits: Limits) -> dict:
    """One trial's scores from its scenarios' run results (``sweep.run.run_one`` dicts)."""
    errors = {n: r["error"] for n, r in zip(names, results, strict=True) if "error" in r}
    if errors:
        return {"error": "; ".join(f"{n}: {e}" for n, e in errors.items())}
    seps = [_finite(r["min_separation_m"]) for r in results]
    min_sep = min(seps)
    saturation = max(r["saturated_fraction"] for r in results)
    constraints = [limits.safety_distance_m - min(min_sep, 1e6), saturation - limits.max_saturation]
    iae = [r["iae"] for r in results]
    effort = [r["control_effort"] for r in results]
    return {
        "iae": sum(iae) / len(iae),
        "control_effort": sum(effort) / len(effort),
        "min_separation_m": min_sep,
        "saturated_fraction": saturation,
        "constraints": constraints,
        "feasible": all(c <= 0.0 for c in constraints),
        "scenarios": {
            n: {k: r.get(k) for k in _PER_SCENARIO} for n, r in zip(names, results, strict=True)
        },
    }


_PER_SCENARIO = (
    "iae",
    "control_effort",
    "min_separation_m",
    "saturated_fraction",
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "converge_time_s",
    "safety_intervention_fraction",
    "wall_time_s",
)


def _finite(x) -> float:
    """A run whose vehicles never flew together has no separation: no pair came close."""
    return math.inf if x is None else float(x)


def best(history: list[dict]) -> dict | None:
    """The feasible trial with the lowest IAE (Optuna's ``best_trial`` ignores constraints)."""
    feasible = [h for h in history if h.get("feasible")]
    return min(feasible, key=lambda h: (h["iae"], h["number"])) if feasible else None


def pareto(history: list[dict]) -> list[dict]:
    """Feasible trials no other feasible trial beats on both IAE and control effort."""
    feasible = sorted(
        (h for h in history if h.get("feasible")), key=lambda h: (h["control_effort"], h["iae"])
    )
    front, lowest = [], math.inf
    for h in feasible:
        if h["iae"] < lowest:
            front.append(h)
            lowest = h["iae"]
    return front
