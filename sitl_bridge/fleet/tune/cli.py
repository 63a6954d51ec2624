"""``fleet tune FLEET --law pid|asmc|sgasmc --trials N``: the subcommand's arguments and output.

Arguments are checked by argparse types (one-line errors, exit 2) before Optuna, Dask or numba
load; the fleet file is read and its scenarios built before any cluster starts, so a bad file
harms nothing and writes nothing.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from sitl_bridge.fleet.cli_args import add_safety_switch, count, positive_float


def share(text: str) -> float:
    """argparse type: a fraction in (0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise argparse.ArgumentTypeError(f"must be a share in (0, 1], got {text!r}")
    return value


def add_parser(sub) -> None:
    t = sub.add_parser("tune", help="Optuna search of one law's gains on Dask (docs/tuning.md)")
    t.add_argument("config", type=Path)
    t.add_argument("--law", choices=["pid", "asmc", "sgasmc"], required=True)
    t.add_argument("--trials", type=count(1), required=True, help="trials (the budget)")
    t.add_argument("--out", type=Path, required=True, help="study directory to write")
    t.add_argument(
        "--draws", type=count(0), default=4, help="sweep draws per trial besides the mission (4)"
    )
    t.add_argument("--duration", type=positive_float, help="s per draw (default [safety.sweep])")
    t.add_argument(
        "--mission-duration", type=positive_float, help="s of the mission (default: all of it)"
    )
    t.add_argument(
        "--max-saturation", type=share, default=0.2,
        help="largest share of vehicle-samples at a command limit, per scenario (0.2)",
    )  # fmt: skip
    t.add_argument("--seed", type=count(0), default=0, help="TPE sampler seed (0)")
    add_safety_switch(t)
    where = t.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="address of a running Dask scheduler (default: local)")
    where.add_argument("--workers", type=count(1), help="local worker processes (default: CPUs)")


def run(args) -> int:
    from companion.config import ControllerKind
    from sitl_bridge.fleet.tune.objective import Limits
    from sitl_bridge.fleet.tune.scenarios import plan
    from sitl_bridge.fleet.tune.study import TuneOptions, run_tune

    scenarios = plan(
        args.config,
        args.draws,
        safety=args.safety,
        mission_duration_s=args.mission_duration,
        draw_duration_s=args.duration,
    )
    opts = TuneOptions(
        law=ControllerKind(args.law),
        trials=args.trials,
        limits=Limits(scenarios.config.fleet.safety_distance_m, args.max_saturation),
        seed=args.seed,
        scheduler=args.scheduler,
        workers=args.workers,
        command=" ".join(["fleet", *args.argv]),
    )
    summary = run_tune(scenarios, opts, args.out)
    top, base = summary["best"], summary["baseline"]
    if base is not None and base["state"] == "COMPLETE":
        print(f"fleet file's gains: mean IAE {base['iae']:.4f} (feasible: {base['feasible']})")
    print(
        f"{summary['completed']} trials completed, {summary['failed']} failed, "
        f"{summary['feasible']} feasible"
    )
    if top is None:
        print(f"no feasible trial; wrote {args.out}/ (history, pareto.png, report.md)")
        return 1
    params = ", ".join(f"{k} = {v:.4g}" for k, v in top["params"].items())
    print(f"best: trial {top['number']}, mean IAE {top['iae']:.4f} ({params})")
    print(f"wrote {args.out}/ (best.fragment.toml, best.toml, history.csv/json, pareto.png)")
    return 0
