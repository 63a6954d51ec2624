"""``fleet``: check, simulate, compare, sweep, tune and generate fleets.

Errors are one line on stderr and a non-zero exit (2 for bad input), never a traceback: this
command runs as a systemd pre-start check on drones and in scripts on laptops.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from companion.config import ConfigError, load_fleet_config
from sitl_bridge.fleet.cli_args import add_law_overrides, add_safety_switch, count, positive_float


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="fleet", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("check", help="validate a fleet file and print graph, weights and ports")
    c.add_argument("config", type=Path)

    s = sub.add_parser("sim", help="run the mission in process and write a run directory")
    s.add_argument("config", type=Path)
    s.add_argument("--out", type=Path, required=True, help="run directory to write")
    s.add_argument("--plant", choices=["six_dof", "reduced"], help="override [sim] plant")
    add_law_overrides(s)
    s.add_argument("--duration", type=positive_float, help="stop after this many seconds")

    k = sub.add_parser("compare", help="PID vs ASMC vs SGASMC on one scenario and seed")
    k.add_argument("config", type=Path)
    k.add_argument("--out", type=Path, required=True)
    k.add_argument("--plant", choices=["six_dof", "reduced"], help="override [sim] plant")
    k.add_argument("--duration", type=positive_float, help="stop each run after this many seconds")
    add_safety_switch(k)

    w = sub.add_parser(
        "sweep", help="Monte Carlo: random draws flown plain, expanded and expanded + filter"
    )
    w.add_argument("config", type=Path)
    w.add_argument("--runs", type=count(1), required=True, help="number of random draws")
    w.add_argument("--out", type=Path, required=True, help="sweep directory to write")
    w.add_argument(
        "--duration", type=positive_float, help="seconds per run (default [safety.sweep])"
    )
    w.add_argument("--scheduler", help="address of a running Dask scheduler (default: local)")
    w.add_argument("--workers", type=count(1), help="local worker processes (default: CPU count)")

    from sitl_bridge.fleet.sitl import cli as sitl_cli

    sitl_cli.add_parser(sub)

    from sitl_bridge.fleet import command

    command.add_parser(sub)

    from sitl_bridge.fleet.tune import cli as tune_cli

    tune_cli.add_parser(sub)
    from sitl_bridge.fleet.view import cli as view

    view.add_parser(sub)

    n = sub.add_parser("new", help="generate a fleet file (template, scale tests)")
    n.add_argument("--leaders", type=count(1), required=True)
    n.add_argument("--followers", type=count(0), required=True)
    n.add_argument("--safety-distance", type=positive_float, default=0.3)
    n.add_argument("--duration", type=positive_float, default=60.0)
    n.add_argument("--out", type=Path, help="file to write (default: stdout)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    # Ctrl-C must stop a run even when this process inherited SIGINT ignored (started with `&`
    # by a non-interactive shell, as CI runners and scripts do): fleet sitl and sweep own
    # processes that have to be torn down
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return _COMMANDS[args.command](args)
    except ConfigError as exc:
        print(f"fleet: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fleet: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        from sitl_bridge.fleet.figures import FigureError

        if not isinstance(exc, FigureError):
            raise
        print(f"fleet: error: {exc} (states.csv and metrics.json were written)", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"fleet: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1


def _check(args) -> int:
    from sitl_bridge.fleet.check import check_config

    config = load_fleet_config(args.config)
    _, lines = check_config(config)
    print("\n".join(lines))
    print(f"\n{args.config}: OK")
    return 0


def _load_for_run(args):
    import dataclasses

    from sitl_bridge.config import PlantKind
    from sitl_bridge.fleet.check import check_config

    config = load_fleet_config(args.config)
    if getattr(args, "safety", None):
        from sitl_bridge.fleet.sim import with_safety_filter

        config = with_safety_filter(config, args.safety)
    sim, _ = check_config(config)
    if getattr(args, "plant", None):
        sim = dataclasses.replace(
            sim, sim=dataclasses.replace(sim.sim, plant=PlantKind(args.plant))
        )
    return config, sim


def _sim(args) -> int:
    from companion.config import ControllerKind
    from sitl_bridge.fleet.figures import FigureWorkers
    from sitl_bridge.fleet.progress import ProgressBar
    from sitl_bridge.fleet.sim import RunOptions, simulate

    config, sim = _load_for_run(args)
    opts = RunOptions(
        controller=ControllerKind(args.controller) if args.controller else None,
        collision_avoidance=False if args.no_avoidance else None,
        duration_s=args.duration,
    )
    with FigureWorkers() as figures:  # they import matplotlib while the loop flies
        bar = ProgressBar("fleet sim")
        run = simulate(config, sim, opts, progress=bar)
        bar.close()
        return _write_sim(args, config, sim, run, figures)


def _write_sim(args, config, sim, run, figures) -> int:
    from sitl_bridge.fleet.figures import run_figures
    from sitl_bridge.fleet.rundir import score, write_run

    # every figure but the separation plot needs only the record: drawn while the run is scored
    safety_m, filtered = config.fleet.safety_distance_m, run.safety_filter.value == "cbf"
    figures.start(args.out, run.record, run_figures(run.record, safety_m, filtered, None))
    metrics = score(run.record, config, sim.sim.settle_s, sim.sim.airborne_altitude_m)
    details = {
        "sim_time_s": run.sim_time_s,
        "wall_time_s": run.wall_time_s,
        "real_time_factor": run.sim_time_s / max(run.wall_time_s, 1e-9),
        "plant": run.plant.value,
        "controller": run.controller.value,
        "collision_avoidance": run.collision_avoidance,
        "safety_filter": run.safety_filter.value,
        "neighbour_feedforward": config.controller.neighbour_feedforward.value,
        "vehicles": len(config.vehicles),
        "wind_model": sim.wind.model.value,
        "wind_seed": sim.wind.seed,
    }
    written = write_run(
        args.out, config, run.record, metrics, title="fleet sim", details=details, figures=figures
    )
    _summary(written, args.out)
    return 0 if written["collisions"] == 0 else 1


def _summary(m: dict, out: Path) -> None:
    from sitl_bridge.fleet.metrics import HEADLINE

    print(json.dumps({k: m.get(k) for k in (*HEADLINE, "real_time_factor")}, indent=1))
    print(f"wrote {out}/ (states.csv, metrics.json, report.md, plots)")


def _compare(args) -> int:
    from sitl_bridge.fleet.compare import compare

    config, sim = _load_for_run(args)
    result = compare(config, sim, args.out, duration_s=args.duration)
    for name in ("pid", "asmc", "sgasmc"):
        r = result[name]
        print(
            f"{name:>7}: iae {r['iae']:.3f}  control_effort {r['control_effort']:.1f}  "
            f"error_rms {r['error_rms']:.4f}"
        )
    print(f"wrote {args.out}/ (comparison.json, report.md, comparison.png)")
    return 0


def _sweep(args) -> int:
    from sitl_bridge.fleet.sweep.study import run_sweep

    result = run_sweep(
        args.config,
        args.runs,
        args.out,
        duration_s=args.duration,
        scheduler=args.scheduler,
        workers=args.workers,
        command=" ".join(["fleet", *args.argv]),
    )
    for arm, a in result["arms"].items():
        lo, hi = a["collision_rate_ci95"]
        print(
            f"{arm:>9}: {a['collisions']}/{a['runs']} runs below the safety distance "
            f"(rate {a['collision_rate']:.4f}, 95% CI [{lo:.4f}, {hi:.4f}]), "
            f"min separation {a['min_separation_m']['min']:.3f} m"
        )
    print(f"wrote {args.out}/ (sweep.json, report.md, plots, runs/*.toml)")
    errors = sum(a["errors"] for a in result["arms"].values())
    return 0 if result["arms"]["filtered"]["collisions"] == 0 and not errors else 1


def _new(args) -> int:
    from sitl_bridge.fleet.generator import generate

    try:
        text = generate(
            args.leaders,
            args.followers,
            safety_distance_m=args.safety_distance,
            duration_s=args.duration,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def _sitl(args) -> int:
    from sitl_bridge.fleet.sitl import cli as sitl_cli

    return sitl_cli.run(args)


def _tune(args) -> int:
    from sitl_bridge.fleet.tune import cli as tune_cli

    return tune_cli.run(args)


def _command(args) -> int:
    from sitl_bridge.fleet import command

    return command.run(args)


def _view(args) -> int:
    from sitl_bridge.fleet.view import cli as view

    return view.run(args)


_COMMANDS = {
    "check": _check,
    "sim": _sim,
    "compare": _compare,
    "sweep": _sweep,
    "sitl": _sitl,
    "new": _new,
    "command": _command,
    "tune": _tune,
    "view": _view,
}

if __name__ == "__main__":
    raise SystemExit(main())
