"""``fleet view SOURCE``: the browser ground station, live (a fleet file) or replayed (a run).

``fleet view FLEET.toml [--mqtt URL]`` watches the fleet's telemetry and status on its broker
and sends operator commands; ``fleet view RUN_DIR`` replays a run directory's ``states.csv``.
Either way one process serves the page on ``http://HOST:PORT/`` (127.0.0.1:8765 unless told)
and prints that address. Bad arguments, a bad run directory or a port in use are one line
(exit 2, 2, 1); SIGTERM or Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import math
import signal
import sys
from pathlib import Path

from sitl_bridge.fleet.cli_args import positive_float

EXIT_PORT = 1


def add_parser(sub) -> None:
    v = sub.add_parser(
        "view", help="browser ground station: a live fleet (fleet file) or a run (directory)"
    )
    v.add_argument("source", type=Path, help="fleet file (live) or run directory (replay)")
    v.add_argument("--mqtt", metavar="URL", help="live: broker (default: [mqtt] url)")
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    v.add_argument("--port", type=_port, default=8765, help="default 8765; 0 = any free port")
    v.add_argument("--username", help="live: operator's broker user (default: [mqtt] username)")
    v.add_argument("--password-file", type=Path, help="live: its password (first line)")
    v.add_argument(
        "--lost-after", type=positive_float, default=3.0, metavar="S",
        help="live: a vehicle silent this long is lost (default 3 s)",
    )  # fmt: skip
    v.add_argument(
        "--mesh-loss", type=_percent, default=20.0, metavar="PCT",
        help="live: a mesh link losing more than this over --mesh-window is degraded (default 20)",
    )  # fmt: skip
    v.add_argument(
        "--mesh-window", type=positive_float, default=5.0, metavar="S",
        help="live: the window mesh loss is measured over (default 5 s)",
    )  # fmt: skip
    v.add_argument("--lifetime", type=positive_float, metavar="S", help="commands' lifetime")
    v.add_argument("--wait-ack", type=positive_float, default=10.0, metavar="S", help="default 10")
    v.add_argument("--config", type=Path, help="replay: the run's fleet file (safety distance)")


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be in 0..65535, got {value}")
    return value


def _percent(text: str) -> float:
    value = positive_float(text)
    if value >= 100.0:
        raise argparse.ArgumentTypeError(f"must be below 100 %, got {text!r}")
    return value


def run(args) -> int:
    from companion.config import ConfigError
    from sitl_bridge.fleet.view.replay import ReplayError, load_run

    if args.source.is_dir():
        try:
            source = load_run(args.source, args.config)
        except ReplayError as exc:
            raise ConfigError(str(exc)) from None
        what = f"replay of {args.source} (t = {source.t0:g}..{source.t1:g} s)"
    elif args.source.exists():
        source = _live(args)
        what = f"live: fleet {source.config.fleet.name} via {source.broker.url}"
    else:
        raise ConfigError(f"{args.source}: no such fleet file or run directory")
    return asyncio.run(_serve(source, args.host, args.port, what))


def _live(args):
    from companion.bus.messages import MAX_LIFETIME_S
    from companion.config import ConfigError, load_fleet_config
    from sitl_bridge.fleet.command import operator_settings
    from sitl_bridge.fleet.view.live import CommandRules, Live
    from sitl_bridge.fleet.view.meshloss import LinkRules
    from sitl_bridge.fleet.view.model import FleetInfo, LiveFleet

    config = load_fleet_config(args.source)
    args.config = args.source
    settings = operator_settings(config, args)
    lifetime = settings.command_lifetime_s if args.lifetime is None else args.lifetime
    if not (math.isfinite(lifetime) and lifetime <= MAX_LIFETIME_S):
        raise ConfigError(f"--lifetime must be in (0, {MAX_LIFETIME_S:g}] s, got {lifetime:g}")
    links = LinkRules(threshold=args.mesh_loss / 100.0, window_s=args.mesh_window)
    fleet = LiveFleet(FleetInfo.from_config(config), lost_after_s=args.lost_after, links=links)
    return Live(config, settings, fleet, CommandRules(lifetime, args.wait_ack))


async def _serve(source, host: str, port: int, what: str) -> int:
    from aiohttp import web

    from sitl_bridge.fleet.view.live import Live
    from sitl_bridge.fleet.view.server import build_app

    runner = web.AppRunner(build_app(source), access_log=None, handle_signals=False)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port, reuse_address=False)
        try:
            await site.start()
        except OSError as exc:
            reason = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            print(f"fleet: error: cannot serve on {host}:{port}: {reason}", file=sys.stderr)
            return EXIT_PORT
        bound = site._server.sockets[0].getsockname()  # the real port when asked for 0
        print(f"fleet view: http://{bound[0]}:{bound[1]}/ ({what})", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGTERM, stop.set)
        async with asyncio.TaskGroup() as group:
            if isinstance(source, Live):
                monitor = group.create_task(source.monitor())
            await stop.wait()
            if isinstance(source, Live):
                monitor.cancel()
        print("fleet view: stopped", flush=True)
        return 0
    finally:
        with contextlib.suppress(Exception):
            await runner.cleanup()
