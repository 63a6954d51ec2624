"""One reader of ``/proc/<pid>/stat`` for the tools and benchmarks that sample a process's CPU.

The command name sits in parentheses and may hold spaces or ``)``, so the fields are split after
its last ``)``. Linux only. Errors are the caller's: OSError once the process is gone, ValueError
or IndexError on a line that is not a stat line.
"""

from __future__ import annotations

import os
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")
"""Clock ticks per second, the unit of the CPU fields."""


def stat(pid: int | str) -> tuple[str, list[str]]:
    """(command name, the fields after it): ``fields[0]`` is the state, ``[1]`` the parent pid,
    ``[11]`` and ``[12]`` the user and system CPU in clock ticks (proc(5) fields 3, 4, 14, 15)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    return text[text.index("(") + 1 : text.rindex(")")], text.rsplit(")", 1)[1].split()


def cpu_seconds(fields: list[str]) -> float:
    """User + system CPU seconds from the fields of :func:`stat`."""
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def process_cpu_s(pid: int | str) -> float:
    """User + system CPU seconds a process has used so far."""
    return cpu_seconds(stat(pid)[1])
