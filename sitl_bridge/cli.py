"""``sitl-bridge``: emulated PX4 autopilots for a fleet, on the batched 6-DOF physics.

    sitl-bridge --config FLEET.toml [--vehicles ID,...] [--lockstep | --realtime]
                [--out DIR] [--gcs] [--duration S] [--mission-zero S|stdin]
                [--log-level LEVEL]

Each served vehicle k (its position in the fleet file) is PX4 instance k: sysid k+1, compid 1,
UDP 14580+k → 14540+k (and 18570+k → 14550 with ``--gcs``) unless ``[sitl]`` says otherwise.
Prints ``sitl-bridge: ready ...`` on stdout once every endpoint is bound. Exit status: 0 after a
clean stop, 2 for a bad argument or config (one line on stderr), 1 when it cannot start.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from companion.config import ConfigError, load_fleet_config
from sitl_bridge.fleet.cli_args import positive_float


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        raise ConfigError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sitl-bridge", description="Emulated PX4 autopilots for a fleet.")
    p.add_argument("--config", required=True, type=Path, help="fleet file (TOML)")
    p.add_argument("--vehicles", help="comma-separated ids to serve (default: all)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="step when companions answer")
    clock.add_argument("--realtime", action="store_true", help="follow the wall clock")
    p.add_argument("--out", type=Path, help="write states.csv and bridge_stats.json here")
    p.add_argument("--gcs", action="store_true", help="also open the GCS links (18570+k)")
    p.add_argument("--duration", type=positive_float, help="stop after this many simulated seconds")
    p.add_argument(
        "--mission-zero",
        metavar="S|stdin",
        help="bridge time of mission time 0, which [wind] start_s counts from (default: the "
        "fleet file's start_at_s, or 0 for start = \"fleet\"); 'stdin': fleet sitl says",
    )
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


def _select(config, text: str | None):
    if not text:
        return config.vehicles
    wanted = [s.strip() for s in text.split(",") if s.strip()]
    if not wanted:
        raise ConfigError("--vehicles: give at least one vehicle id")
    if len(set(wanted)) != len(wanted):
        raise ConfigError("--vehicles: an id is listed twice")
    chosen = {config.vehicle(vid).id for vid in wanted}  # raises for unknown ids
    return tuple(v for v in config.vehicles if v.id in chosen)


def _spec(argv: list[str] | None):
    from sitl_bridge.bridge.core import tick_us_for
    from sitl_bridge.bridge.endpoints import resolve_endpoints
    from sitl_bridge.bridge.mission_clock import parse_mission_zero
    from sitl_bridge.bridge.runner import RunSpec
    from sitl_bridge.config import ClockMode, load_simulation_config

    args = _parser().parse_args(argv)
    config = load_fleet_config(args.config)
    try:
        sim = load_simulation_config(config)
    except ConfigError as exc:
        raise ConfigError(f"{args.config}: {exc}") from None
    clock = sim.sitl.clock
    if args.lockstep:
        clock = ClockMode.LOCKSTEP
    elif args.realtime:
        clock = ClockMode.REALTIME
    served = _select(config, args.vehicles)
    tick_us_for(config, sim, clock)
    endpoints = resolve_endpoints(config, sim.sitl, served, args.gcs or sim.sitl.gcs)
    # None: what the fleet file says (start_at_s, or 0 when agreed at run time)
    zero = None if args.mission_zero is None else parse_mission_zero(args.mission_zero)
    spec = RunSpec(config, sim, tuple(served), endpoints, clock, args.out, args.duration, zero)
    return spec, args.log_level


def _ready(spec):
    def announce(bridge) -> None:
        for e in spec.endpoints:
            peer = f"{e.peer[0]}:{e.peer[1]}" if e.peer else "senders"
            gcs = f", gcs {e.gcs_bind[0]}:{e.gcs_bind[1]}" if e.gcs_bind else ""
            print(
                f"sitl-bridge: vehicle {e.vehicle_id} sysid {e.index + 1} "
                f"udp {e.bind[0]}:{e.bind[1]} -> {peer}{gcs}",
                flush=True,
            )
        print(
            f"sitl-bridge: ready ({spec.clock.value}, {len(spec.served)} vehicles, "
            f"tick {bridge.dt * 1000:g} ms)",
            flush=True,
        )

    return announce


def main(argv: list[str] | None = None) -> int:
    try:
        spec, level = _spec(argv)
    except ConfigError as exc:
        print(f"sitl-bridge: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=level.upper(), stream=sys.stderr, format="sitl-bridge: %(levelname)s %(message)s"
    )
    from sitl_bridge.bridge.runner import StartError, serve
    from sitl_bridge.vehicle.plant import warm_up

    warm_up()
    try:
        asyncio.run(serve(spec, _ready(spec)))
    except StartError as exc:
        print(f"sitl-bridge: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
