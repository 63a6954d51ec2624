"""The ``fleet sitl`` subcommand: arguments, progress on the terminal, exit status."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from companion.config import ConfigError


def add_parser(sub) -> None:
    s = sub.add_parser("sitl", help="fly the fleet as real processes (bridge + companions)")
    s.add_argument("config", type=Path)
    s.add_argument("--out", type=Path, required=True, help="run directory to write")
    clock = s.add_mutually_exclusive_group()
    clock.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated time advances with the companions (default)",
    )
    clock.add_argument("--realtime", action="store_true", help="follow the wall clock")
    s.add_argument("--mqtt", metavar="URL", help="operator broker for every companion")
    s.add_argument(
        "--controller", choices=["sgasmc", "asmc", "pid"], help="override [controller] kind"
    )
    s.add_argument(
        "--no-avoidance",
        action="store_true",
        help="plain containment error (collision_avoidance = false)",
    )
    s.add_argument(
        "--safety",
        choices=["cbf", "off"],
        help="override [safety] filter (off = the paper's method alone)",
    )
    s.add_argument(
        "--kill",
        action="append",
        default=[],
        metavar="ID@T",
        help="SIGKILL vehicle ID's companion at mission time T (failure drills)",
    )
    s.add_argument(
        "--no-sim", action="store_true", help="skip the fleet sim reference run in report.md"
    )
    s.add_argument("--timeout", type=float, help="give up after this many wall seconds")


def _kills(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        vid, sep, at = item.partition("@")
        try:
            t = float(at)
        except ValueError:
            t = float("nan")
        if not sep or not vid or not t >= 0.0:
            raise ConfigError(f"--kill: expected ID@SECONDS, got {item!r}")
        out.append((vid, t))
    return tuple(out)


def _overrides(args) -> tuple[tuple[str, str, object], ...]:
    out: list[tuple[str, str, object]] = []
    if args.controller:
        out.append(("controller", "kind", args.controller))
    if args.no_avoidance:
        out.append(("controller", "collision_avoidance", False))
    if args.safety:
        out.append(("safety", "filter", args.safety))
    return tuple(out)


def run(args) -> int:
    from sitl_bridge.fleet.sitl import SitlOptions, ports_in_use, run_processes, start_run
    from sitl_bridge.fleet.sitl_score import score_run

    if args.timeout is not None and not args.timeout > 0:
        raise ConfigError(f"--timeout must be > 0, got {args.timeout:g}")
    options = SitlOptions(
        out=args.out,
        lockstep=not args.realtime,
        mqtt_url=args.mqtt,
        overrides=_overrides(args),
        kill=_kills(args.kill),
        wall_timeout_s=args.timeout,
    )
    run_ = start_run(args.config, options)
    started = time.monotonic()

    def say(line: str) -> None:
        print(
            f"[fleet sitl {time.monotonic() - started:6.1f} s] {line}", file=sys.stderr, flush=True
        )

    run_processes(run_, progress=say)
    say("scoring the ground truth")
    metrics, status = score_run(run_, compare_with_sim=not args.no_sim)
    from sitl_bridge.config import load_simulation_config

    busy = ports_in_use(run_.config, load_simulation_config(run_.config).sitl.bind_base_port)
    if busy:
        metrics.setdefault("failures", []).append(f"ports still bound: {', '.join(busy)}")
        status = status or 3
    keys = (
        "min_separation_m",
        "collisions",
        "containment_error_rms_m",
        "tracking_error_rms_m",
        "iae",
        "control_effort",
        "real_time_factor",
        "failures",
    )
    import json

    print(json.dumps({k: metrics.get(k) for k in keys}, indent=1))
    print(f"wrote {args.out}/ (states.csv, metrics.json, report.md, processes.json, logs/)")
    return status
