"""Enter a named network namespace from this thread, briefly, to open sockets or sysctls there.

A socket belongs to the namespace its creating thread was in, for ever; so a test can hold
sockets in several namespaces from one process. Only this thread moves, and it always moves
back (Python 3.11 has no ``os.setns``, hence ctypes).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
from collections.abc import Iterator
from pathlib import Path

from sitl_bridge.impairment.system import ImpairmentError

CLONE_NEWNET = 0x40000000
NETNS_DIR = Path("/run/netns")
_libc = ctypes.CDLL(None, use_errno=True)


def _setns(fd: int, what: str) -> None:
    if _libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise ImpairmentError(f"setns into {what}: {os.strerror(err)}")


@contextlib.contextmanager
def inside(name: str) -> Iterator[None]:
    """Run the block with this thread in namespace ``name`` (then back where it was)."""
    try:
        target = os.open(NETNS_DIR / name, os.O_RDONLY)
    except OSError as exc:
        raise ImpairmentError(f"network namespace {name}: {exc.strerror}") from None
    home = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        _setns(target, name)
        try:
            yield
        finally:
            _setns(home, "the original namespace")
    finally:
        os.close(target)
        os.close(home)


def write_sysctl(name: str, key: str, value: str) -> bool:
    """Write ``/proc/sys/<key>`` inside namespace ``name``; False if the kernel has no such key."""
    with inside(name):
        path = Path("/proc/sys") / key
        if not path.exists():
            return False
        path.write_text(value)
    return True
