"""Run one ``fleet`` command in this process and print its wall time, this process's CPU and
its children's CPU (the figure workers of ``fleet sim``).

The command's own process is the critical path on two cores (the workers draw beside it), and
CPU figures move far less than wall ones on a shared box. Usage, from the repository:
``PYTHONPATH=. python tools/cpu_split.py sim configs/paper.toml --out DIR``.
"""

from __future__ import annotations

import contextlib
import resource
import runpy
import sys
import time


def main() -> None:
    start = time.perf_counter()
    sys.argv = ["fleet", *sys.argv[1:]]
    with contextlib.suppress(SystemExit):
        runpy.run_module("sitl_bridge.fleet.cli", run_name="__main__")
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(
        f"wall {time.perf_counter() - start:.1f} s; main process CPU "
        f"{own.ru_utime + own.ru_stime:.2f} s; children CPU "
        f"{children.ru_utime + children.ru_stime:.2f} s",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
