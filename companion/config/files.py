"""Files a fleet file names (key files, password files, log folders): read safely, one-line errors.

A fleet file is hostile input too: it may name a FIFO (a read blocks forever), ``/dev/zero``
(a read never ends), a directory, a binary file, a NUL character (``ValueError`` from every OS
call), or ``~nobody/...`` (``expanduser`` raises RuntimeError). Every such case is a
:class:`ConfigError` naming the key.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from companion.config.reader import TableReader

MAX_SECRET_BYTES = 4096
"""Key and password files are tens of bytes; anything larger is not one."""


def user_path(r: TableReader, key: str, text: str, base: Path | None = None) -> Path:
    """``text`` with ``~`` expanded, relative to ``base`` (the fleet file's folder) if given."""
    if "\0" in text:  # TOML allows "\u0000"; the OS calls would raise ValueError
        r.fail(key, "contains a NUL character")
    try:
        path = Path(text).expanduser()
    except RuntimeError:
        r.fail(key, f"cannot expand {text[:80]!r}: no such user's home folder")
    if not path.is_absolute() and base is not None:
        path = base / path
    return path


def read_small_file(
    r: TableReader, key: str, path: Path, limit: int = MAX_SECRET_BYTES
) -> tuple[bytes, os.stat_result]:
    """The bytes of a regular file of at most ``limit`` bytes, and its status; never blocks
    (opened non-blocking and checked to be a regular file before reading)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except (OSError, ValueError) as exc:
        r.fail(key, f"cannot read {path} ({getattr(exc, 'strerror', None) or exc})")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            r.fail(key, f"{path} is not a regular file")
        data = os.read(fd, limit + 1)
    except OSError as exc:
        r.fail(key, f"cannot read {path} ({exc.strerror or exc})")
    finally:
        os.close(fd)
    if len(data) > limit:
        r.fail(key, f"{path} is larger than {limit} bytes")
    return data, st
