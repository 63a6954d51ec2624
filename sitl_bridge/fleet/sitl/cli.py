"""The ``fleet sitl`` subcommand: arguments, progress on the terminal, exit status."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from companion.config import ConfigError
from sitl_bridge.fleet.cli_args import add_law_overrides, positive_float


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
        "--autopilot",
        choices=("bridge", "px4"),
        default="bridge",
        help="bridge: one sitl-bridge emulating every PX4 (default); px4: one real PX4 SIH "
        "per vehicle (real time; docs/sitl-bridge.md)",
    )
    s.add_argument(
        "--px4",
        type=Path,
        metavar="BUILD_DIR",
        help="PX4's build/px4_sitl_default (default: $PX4_SITL_BUILD)",
    )
    add_law_overrides(s)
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
    s.add_argument("--timeout", type=positive_float, help="give up after this many wall seconds")
    net = s.add_argument_group(
        "network namespaces (root; docs/impairment.md)",
        "each companion in its own namespace, the mesh over veths with these impairments; "
        "MAVLink to the bridge stays on an unimpaired point-to-point link",
    )
    net.add_argument("--netns", action="store_true", help="run the companions in namespaces")
    net.add_argument("--loss", type=float, metavar="PCT", help="mesh loss per receiver, 0-100 %%")
    net.add_argument("--rate", type=float, metavar="KBIT", help="mesh egress rate, kbit/s (tbf)")
    net.add_argument("--delay", type=float, metavar="MS", help="mesh delay, ms (delay stage)")
    net.add_argument("--jitter", type=float, metavar="MS", help="± uniform jitter, ms")


def _kills(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        vid, sep, at = item.partition("@")
        try:
            t = float(at)
        except ValueError:
            t = float("nan")
        if not sep or not vid or not 0.0 <= t < float("inf"):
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


def _impairment(args):
    """``--netns`` and its values as an Impairment (None without it); one-line errors."""
    given = [f"--{n}" for n in ("loss", "rate", "delay", "jitter") if getattr(args, n) is not None]
    if not args.netns:
        if given:
            raise ConfigError(f"{', '.join(given)} need{'s' if len(given) == 1 else ''} --netns")
        return None
    loss, rate = args.loss or 0.0, args.rate
    delay, jitter = args.delay or 0.0, args.jitter or 0.0
    if not 0.0 <= loss <= 100.0:
        raise ConfigError(f"--loss must be 0-100 %, got {loss:g}")
    if rate is not None and not 8.0 <= rate <= 10_000_000.0:
        raise ConfigError(f"--rate must be 8-10000000 kbit/s, got {rate:g}")
    if not 0.0 <= delay <= 10_000.0:
        raise ConfigError(f"--delay must be 0-10000 ms, got {delay:g}")
    if not 0.0 <= jitter <= delay:
        raise ConfigError(f"--jitter must be 0 to --delay ({delay:g} ms), got {jitter:g}")
    from sitl_bridge.impairment import Impairment

    return Impairment(loss_pct=loss, kbit=rate, delay_ms=delay, jitter_ms=jitter)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _options(args):
    """The run's options from the command line; one-line refusals of what cannot go together."""
    from sitl_bridge.fleet.sitl.run import SitlOptions

    px4 = args.autopilot == "px4"
    if px4 and args.lockstep:
        raise ConfigError("--autopilot px4 runs in real time only (PX4 SIH keeps its own clock)")
    if args.px4 is not None and not px4:
        raise ConfigError("--px4 needs --autopilot px4")
    build = args.px4 or (
        Path(os.environ["PX4_SITL_BUILD"]) if os.environ.get("PX4_SITL_BUILD") else None
    )
    return SitlOptions(
        out=args.out,
        lockstep=not (args.realtime or px4),
        autopilot=args.autopilot,
        px4_build=build if px4 else None,
        mqtt_url=args.mqtt,
        overrides=_overrides(args),
        kill=_kills(args.kill),
        wall_timeout_s=args.timeout,
        netns=_impairment(args),
    )


def _check_ports_free(run_, px4: bool) -> None:
    """Every fleet port free after teardown, else a process failure (before scoring, so
    metrics.json and report.md say it too)."""
    if px4:  # PX4's own ports per instance, not the bridge's
        from sitl_bridge.px4sitl.fleet import busy_ports

        busy = busy_ports(run_.config, companions=True)
    else:
        from sitl_bridge.fleet.sitl.start import ports_in_use

        busy = ports_in_use(run_.config)
    if busy:
        message = f"ports still bound after teardown: {', '.join(busy)}"
        run_.failures.append(message)
        run_.process_failures.append(message)


def run(args) -> int:
    from sitl_bridge.fleet.sitl.processes import run_processes
    from sitl_bridge.fleet.sitl.run import SitlError
    from sitl_bridge.fleet.sitl.start import start_run

    px4 = args.autopilot == "px4"
    options = _options(args)
    try:
        run_ = start_run(args.config, options)
    except SitlError as exc:  # a fleet port is taken: nothing was started or written
        print(f"fleet: error: {exc}", file=sys.stderr)
        return 3
    started = time.monotonic()

    def say(line: str) -> None:
        print(
            f"[fleet sitl {time.monotonic() - started:6.1f} s] {line}", file=sys.stderr, flush=True
        )

    # SIGTERM unwinds like Ctrl-C, so the finally blocks stop every process and remove the
    # namespaces: a harness stopped by a CI timeout must not leave a fleet flying
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        if options.netns is None:
            run_processes(run_, progress=say)
        else:
            from sitl_bridge.impairment import ImpairmentError

            try:
                run_processes(run_, progress=say)
            except ImpairmentError as exc:
                print(f"fleet: error: {exc}", file=sys.stderr)
                return 3
    except SitlError as exc:
        print(f"fleet: error: {exc}", file=sys.stderr)
        return 3
    finally:
        signal.signal(signal.SIGTERM, previous)
    _check_ports_free(run_, px4)
    say("scoring the ground truth")
    return _score_and_report(run_, args, options, say)


def _score_and_report(run_, args, options, say) -> int:
    """Score the run, print its headline metrics; a truth that cannot be scored is one line."""
    # imported here, not above: scipy and matplotlib take seconds, and a bad argument or an
    # interrupted run must not wait for them
    import json

    from sitl_bridge.fleet.metrics import HEADLINE
    from sitl_bridge.fleet.sitl.run import EXIT_SAFETY
    from sitl_bridge.fleet.sitl.score import score_run

    try:
        metrics, status = score_run(run_, compare_with_sim=not args.no_sim)
    except ValueError as exc:  # the truth holds no complete sample of the mission
        print(f"fleet sitl: cannot score {options.out}: {exc}", file=sys.stderr)
        return EXIT_SAFETY
    keys = (*HEADLINE, "height_band_excess_m", "real_time_factor", "failures")
    if options.netns is not None:
        imp = metrics.get("impairment", {})
        link, mesh = imp.get("link", {}), imp.get("mesh", {})
        say(
            f"mesh: nft loss {link.get('nft_loss_pct')} %, tbf drops {link.get('tbf_dropped')}, "
            f"gap loss {mesh.get('gap_loss_pct')} %, latency p50/p99 "
            f"{mesh.get('latency_p50_ms')}/{mesh.get('latency_p99_ms')} ms"
        )
    print(json.dumps({k: metrics.get(k) for k in keys}, indent=1))
    print(f"wrote {args.out}/ (states.csv, metrics.json, report.md, processes.json, logs/)")
    return status
