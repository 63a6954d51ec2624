"""Running ip/tc/nft: one place that turns their failures into one-line errors."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

TOOLS = ("ip", "tc", "nft")


class ImpairmentError(RuntimeError):
    """A topology or impairment step failed; the message is one line saying what."""


def need(what: str) -> ImpairmentError:
    return ImpairmentError(f"this needs root and iproute2/nftables: {what}")


def require_root_tools() -> None:
    """Fail early, in one line, rather than half-way through building a topology."""
    if os.geteuid() != 0:
        raise need("not running as root")
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        raise need(f"{', '.join(missing)} not found on PATH")


def run(argv: Sequence[str], stdin: str | None = None, *, check: bool = True) -> str:
    """Run a tool, return its stdout; on failure raise with its first line of stderr."""
    try:
        done = subprocess.run(
            list(argv), input=stdin, capture_output=True, text=True, timeout=60, check=False
        )
    except FileNotFoundError:
        raise need(f"{argv[0]} not found") from None
    except subprocess.TimeoutExpired:
        raise ImpairmentError(f"{' '.join(argv[:4])} did not finish in 60 s") from None
    if check and done.returncode != 0:
        lines = [ln for ln in done.stderr.splitlines() if ln.strip()] or [f"exit {done.returncode}"]
        raise need(f"`{' '.join(argv[:5])}` failed: {lines[0].strip()}")
    return done.stdout


def batch(argv: Sequence[str], lines: Sequence[str], *, force: bool = False) -> None:
    """``ip -batch -`` / ``tc -batch -``: many commands for the price of one process."""
    if lines:
        head = [argv[0], "-force", *argv[1:]] if force else list(argv)
        run([*head, "-batch", "-"], "\n".join(lines) + "\n", check=not force)
