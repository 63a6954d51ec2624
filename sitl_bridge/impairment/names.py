"""Names of a run's namespaces and links, and who owns a run.

Every object a topology creates is named from ``PREFIX + run id``: namespaces ``qf<run>-<k>``
and ``qf<run>-hub``, and the root namespace's autopilot-link ends ``qf<run>-<k>`` (the only
interfaces outside the run's own namespaces). A run is *live* while its owner holds an flock
on ``/run/quadfleet-netns/<run>.lock``; the kernel drops that lock when the owner dies, even by
SIGKILL, so a cleanup can tell a crashed run's leftovers from a concurrent engineer's live run.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import time
from collections.abc import Iterator
from pathlib import Path

from sitl_bridge.impairment.system import ImpairmentError

PREFIX = "qf"
LOCK_DIR = Path("/run/quadfleet-netns")
_ALLOC = ".alloc.lock"
_RUN_ID = re.compile(r"^[0-9a-z]{1,6}$")
_ALPHABET = "0123456789abcdefghijklmnopqrstuvwxyz"


def check_run_id(run_id: str) -> str:
    if not _RUN_ID.match(run_id):
        raise ImpairmentError(
            f"run id {run_id!r}: use 1-6 lower-case letters or digits (interface names are "
            "limited to 15 characters)"
        )
    return run_id


def new_run_id() -> str:
    return "".join(secrets.choice(_ALPHABET) for _ in range(4))


def vehicle_ns(run_id: str, k: int) -> str:
    return f"{PREFIX}{run_id}-{k}"


def hub_ns(run_id: str) -> str:
    return f"{PREFIX}{run_id}-hub"


def root_link(run_id: str, k: int) -> str:
    """Root-namespace end of vehicle k's autopilot link (same spelling as its namespace)."""
    return f"{PREFIX}{run_id}-{k}"


def parse(name: str, prefix: str = PREFIX) -> str | None:
    """Run id of a name this package created, None for anything else."""
    m = re.match(rf"^{re.escape(prefix)}([0-9a-z]{{1,6}})-(hub|\d{{1,3}})$", name)
    return m.group(1) if m else None


def _lock_path(run_id: str) -> Path:
    return LOCK_DIR / f"{run_id}.lock"


def claim(run_id: str) -> int:
    """Take the run's ownership lock (held until :func:`release`); refuses a live run."""
    LOCK_DIR.mkdir(mode=0o755, parents=True, exist_ok=True)
    fd = os.open(_lock_path(run_id), os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ImpairmentError(f"run {run_id!r} is in use by another live process") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def release(run_id: str, fd: int) -> None:
    with contextlib.suppress(FileNotFoundError):
        _lock_path(run_id).unlink()
    os.close(fd)


def lock_exists(run_id: str) -> bool:
    return _lock_path(run_id).exists()


@contextlib.contextmanager
def if_dead(run_id: str) -> Iterator[bool]:
    """Yields True (holding the run's lock) when its owner is gone; False while it lives."""
    try:
        fd = os.open(_lock_path(run_id), os.O_RDWR)
    except FileNotFoundError:
        yield True  # never claimed, or claimed by a process whose lock file was removed
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True
        with contextlib.suppress(FileNotFoundError):
            _lock_path(run_id).unlink()
    finally:
        os.close(fd)


@contextlib.contextmanager
def allocation_lock(timeout_s: float = 60.0) -> Iterator[None]:
    """Serialises building topologies and cleaning up (address choice, liveness checks)."""
    LOCK_DIR.mkdir(mode=0o755, parents=True, exist_ok=True)
    fd = os.open(LOCK_DIR / _ALLOC, os.O_CREAT | os.O_RDWR, 0o644)
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                    raise
                if time.monotonic() > deadline:
                    raise ImpairmentError(
                        f"{LOCK_DIR / _ALLOC} held for {timeout_s:g} s by another topology"
                    ) from None
                time.sleep(0.02)
        yield
    finally:
        os.close(fd)
