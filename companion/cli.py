"""``companion``: one drone's onboard process (issue 4, not built yet).

The console script exists so the installed command names are stable; until the process is
built it says so in one line and exits 2 rather than pretending to fly.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print(
        "companion: not built yet (the per-drone process is issue 4); "
        "use `fleet sim` for in-process runs",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
