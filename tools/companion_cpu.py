"""Each running companion's CPU, as a share of one core, while a fleet flies.

Run beside ``fleet sitl`` (``python tools/companion_cpu.py [SKIP_S]``): it polls /proc for
``companion.cli`` processes, takes a first sample SKIP_S (default 20) seconds after it first sees
each (start-up and numba cache loading excluded) and a last one before the process goes, then
prints ``FLEETFILE:VEHICLE: P % of a core over N s`` once every companion has exited. Linux only.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from proc_cpu import process_cpu_s  # tools/ is on sys.path when this runs as a script


def _companion(pid: str) -> tuple[str, float] | None:
    """(fleet file:vehicle, CPU seconds) of a companion process, else None."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        if b"companion.cli" not in argv:
            return None
        config = argv[argv.index(b"--config") + 1].decode().rsplit("/", 1)[-1]
        label = f"{config}:{argv[argv.index(b'--vehicle') + 1].decode()}"
        return label, process_cpu_s(pid)
    except (OSError, ValueError, IndexError):
        return None


def main() -> None:
    skip = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    seen: dict[str, dict] = {}
    idle = 0
    while idle <= 3:
        found = False
        for pid in filter(str.isdigit, os.listdir("/proc")):
            got = _companion(pid)
            if got is None:
                continue
            found, now = True, time.monotonic()
            s = seen.setdefault(pid, {"label": got[0], "t0": now, "first": None})
            if s["first"] is None and now - s["t0"] >= skip:
                s["first"] = (now, got[1])
            s["last"] = (now, got[1])
        idle = idle + 1 if (seen and not found) else 0
        time.sleep(0.5)
    for s in sorted(seen.values(), key=lambda s: s["label"]):
        if s["first"] and s["last"][0] > s["first"][0]:
            (t0, c0), (t1, c1) = s["first"], s["last"]
            print(
                f"{s['label']}: {100 * (c1 - c0) / (t1 - t0):.1f} % of a core over {t1 - t0:.0f} s"
            )


if __name__ == "__main__":
    main()
