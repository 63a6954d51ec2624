"""``companion --config FLEET.toml --vehicle ID [--mavlink URL] [--log DIR] [--lockstep]``.

Bad input (config, vehicle id, URL, log directory) is one line on stderr and exit 2, before any
socket opens; an unreachable autopilot or a socket that cannot open (MAVLink or mesh port in use)
is one line and exit 3; a refused flight exit 1 (the table in docs/companion.md).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from pathlib import Path

from companion.config import ConfigError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _url(text: str) -> str:
    """``--mavlink`` must say something: an empty URL is refused, not replaced by the default."""
    if not text.strip():
        raise argparse.ArgumentTypeError(
            "empty URL (udpin:HOST:PORT, udpout:HOST:PORT, serial:DEV)"
        )
    return text


def _check_log_dir(companion) -> None:
    """The recorder's directory exists (or is created now) and is writable, before takeoff."""
    from companion.recorder_settings import parse_recorder_section

    config, options = companion.config, companion.options
    settings = parse_recorder_section(config)
    if not settings.enabled or (
        options.log_dir is None and "recorder" not in config.subsystem_tables
    ):
        return
    path, what = (options.log_dir, "--log") if options.log_dir else (settings.dir, "[recorder] dir")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {path}: not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot create it ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: not writable")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="companion", description="One drone's formation-containment process.")
    p.add_argument("--config", type=Path, required=True, help="fleet file (TOML)")
    p.add_argument("--vehicle", required=True, help="this drone's id in the fleet file")
    p.add_argument(
        "--mavlink",
        type=_url,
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
    from companion.mesh.transport import MeshSocketError

    options = CompanionOptions(args.config, args.vehicle, args.mavlink, args.log, args.lockstep)
    try:
        companion = build_companion(options)
        _check_log_dir(companion)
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
    except MeshSocketError as exc:
        print(f"companion: error: {exc.strerror}", file=sys.stderr)
        return EXIT_LINK
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
