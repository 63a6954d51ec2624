"""``companion --config FLEET.toml --vehicle ID [--mavlink URL] [--log DIR] [--lockstep]``.

Bad input (config, vehicle id, URL) is one line on stderr and exit 2, before any socket opens;
an unreachable autopilot is one line and exit 3; a refused flight exit 1.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

from companion.config import ConfigError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="companion", description="One drone's formation-containment process.")
    p.add_argument("--config", type=Path, required=True, help="fleet file (TOML)")
    p.add_argument("--vehicle", required=True, help="this drone's id in the fleet file")
    p.add_argument(
        "--mavlink",
        help="autopilot link, e.g. udpin:0.0.0.0:14540 or "
        "serial:/dev/ttyAMA0:921600 (default: the vehicle's)",
    )
    p.add_argument("--log", type=Path, help="flight recorder directory")
    p.add_argument(
        "--lockstep", action="store_true", help="follow sitl-bridge --lockstep (simulated time)"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log every phase change")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format=f"companion[{args.vehicle}] %(levelname)s %(message)s",
    )
    from companion.app import EXIT_LINK, EXIT_USAGE, CompanionOptions, build_companion
    from companion.link.url import LinkError

    options = CompanionOptions(args.config, args.vehicle, args.mavlink, args.log, args.lockstep)
    try:
        companion = build_companion(options)
    except ConfigError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except LinkError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        return asyncio.run(companion.run())
    except LinkError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_LINK
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
