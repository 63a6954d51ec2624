"""Each law's search space, and the ``[controller]`` fragment a set of its parameters makes.

Every law also tunes the sliding surface's slope lambda (one value for all four axes, as the
paper uses): the three laws act on the same sigma = e' + lambda e, so a contest that tuned the
surface for one law only would not be fair. Initial gains (``k0``) and the PID's integral clamp and
derivative filter stay as the fleet file writes them. Ranges are log-uniform except ``kd``, whose
lower end is 0 (no derivative action); each spans the fleet file's current value.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass

from companion.config import ConfigError, ControllerKind, FleetConfig


@dataclass(frozen=True)
class Param:
    """One searched parameter."""

    key: str
    """Its key in the law's ``[controller.LAW]`` table (``lambda``: in ``[controller]``)."""
    low: float
    """Lower end of the range."""
    high: float
    """Upper end of the range."""
    log: bool = True
    """Sample log-uniformly (else uniformly)."""


LAMBDA = Param("lambda", 0.5, 12.0)
SPACES: dict[ControllerKind, tuple[Param, ...]] = {
    ControllerKind.PID: (
        LAMBDA,
        Param("kp", 0.25, 32.0),
        Param("ki", 0.01, 32.0),
        Param("kd", 0.0, 0.5, log=False),
    ),
    ControllerKind.ASMC: (
        LAMBDA,
        Param("adaptation_rate", 0.05, 64.0),
        Param("epsilon", 0.005, 0.5),
        Param("boundary_layer", 0.05, 4.0),
        Param("k_min", 0.01, 4.0),
    ),
    ControllerKind.SGASMC: (
        LAMBDA,
        Param("alpha", 0.25, 64.0),
        Param("beta", 0.001, 2.0),
    ),
}
"""The searched parameters of each law (docs/tuning.md gives the reasons for each range)."""


def suggest(trial, law: ControllerKind) -> dict[str, float]:
    """Ask an Optuna trial for one point of ``law``'s space."""
    return {p.key: float(trial.suggest_float(p.key, p.low, p.high, log=p.log)) for p in SPACES[law]}


def current(config: FleetConfig, law: ControllerKind) -> dict[str, float]:
    """The fleet file's own gains for ``law``, clipped into its space (the study's first trial).

    lambda is the mean of the x, y, z slopes (the space has one value for all axes).
    """
    gains = getattr(config.controller, law.value)
    lam = sum(config.controller.sliding_lambda[:3]) / 3.0
    values = {"lambda": lam, **{p.key: getattr(gains, p.key) for p in SPACES[law][1:]}}
    return {p.key: min(max(float(values[p.key]), p.low), p.high) for p in SPACES[law]}


def fragment(law: ControllerKind, params: Mapping[str, float]) -> dict:
    """The ``[controller]`` table these parameters make (kind, lambda and the law's gains)."""
    unknown = set(params) - {p.key for p in SPACES[law]}
    if unknown:
        raise ConfigError(f"{law.value}: not a searched parameter: {sorted(unknown)}")
    gains = {k: float(v) for k, v in params.items() if k != "lambda"}
    return {
        "controller": {
            "kind": law.value,
            "lambda": float(params["lambda"]),
            law.value: gains,
        }
    }


def merged(raw: Mapping, patch: Mapping) -> dict:
    """``raw`` (a fleet file's tables) with ``patch`` written over it, table by table."""
    out = copy.deepcopy(dict(raw))
    for key, value in patch.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out
