"""`make demo`'s SITL step: the fleet as real processes, watchable live with `fleet view`.

Starts a local Mosquitto on 127.0.0.1:1883 when one is installed and the port is free, runs
`fleet sitl FLEET --out DIR --mqtt mqtt://127.0.0.1:1883` so every companion reports there, and
stops the broker afterwards, whatever happened. Meanwhile, in another terminal:

    .venv/bin/fleet view configs/paper.toml --mqtt mqtt://127.0.0.1:1883

Without Mosquitto (or with 1883 taken) the fleet flies without the operator bus, as before, and
says why in one line. Exit status: `fleet sitl`'s.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

BROKER = ("127.0.0.1", 1883)


def _port_free(address: tuple[str, int]) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(address)
        except OSError:
            return False
    return True


def _start_broker(out: Path) -> subprocess.Popen | None:
    """A Mosquitto on :data:`BROKER`, or None (and one line saying why)."""
    binary = shutil.which("mosquitto") or (
        "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
    )
    if binary is None:
        print(
            "demo: mosquitto is not installed: the fleet flies without the operator bus",
            file=sys.stderr,
        )
        return None
    if not _port_free(BROKER):
        print(
            f"demo: {BROKER[0]}:{BROKER[1]} is taken: the fleet flies without the operator bus",
            file=sys.stderr,
        )
        return None
    out.mkdir(parents=True, exist_ok=True)
    conf = out / "mosquitto.conf"
    conf.write_text(f"listener {BROKER[1]} {BROKER[0]}\nallow_anonymous true\n")
    log = (out / "mosquitto.log").open("w")
    broker = subprocess.Popen([binary, "-c", str(conf)], stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and broker.poll() is None:
        with contextlib.suppress(OSError), socket.create_connection(BROKER, timeout=0.2):
            return broker
        time.sleep(0.05)
    broker.kill()
    broker.wait()
    print(
        f"demo: mosquitto did not start (see {out / 'mosquitto.log'}): flying without it",
        file=sys.stderr,
    )
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fleet_bin", help="the fleet program (.venv/bin/fleet)")
    parser.add_argument("config")
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    broker = _start_broker(args.out.parent / f"{args.out.name}-broker")
    command = [args.fleet_bin, "sitl", args.config, "--out", str(args.out)]
    if broker is not None:
        command += ["--mqtt", f"mqtt://{BROKER[0]}:{BROKER[1]}"]
        print(
            f"demo: watch it live: .venv/bin/fleet view {args.config} --mqtt mqtt://{BROKER[0]}:{BROKER[1]}",
            file=sys.stderr,
        )
    try:
        return subprocess.call(command)
    finally:
        if broker is not None:
            broker.terminate()
            try:
                broker.wait(timeout=5)
            except subprocess.TimeoutExpired:
                broker.kill()
                broker.wait()


if __name__ == "__main__":
    sys.exit(main())
