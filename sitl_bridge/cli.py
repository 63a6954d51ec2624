"""``sitl-bridge``: emulated PX4 autopilots for a fleet (issue 3, not built yet).

The console script exists so the installed command names are stable; until the bridge is built
it says so in one line and exits 2.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print(
        "sitl-bridge: not built yet (emulated PX4 endpoints are issue 3); "
        "use `fleet sim` for in-process runs",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
