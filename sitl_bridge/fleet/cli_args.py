"""Arguments several ``fleet`` subcommands share, so they read and mean the same everywhere.

Imports nothing heavy: ``fleet`` refuses bad arguments before numba, scipy or matplotlib load.
"""

from __future__ import annotations

import argparse


def add_safety_switch(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--safety",
        choices=["cbf", "off"],
        help="override [safety] filter (off = the paper's method alone)",
    )


def add_law_overrides(parser: argparse.ArgumentParser) -> None:
    """``--controller``, ``--no-avoidance`` and ``--safety``: the paper's variants."""
    parser.add_argument(
        "--controller", choices=["sgasmc", "asmc", "pid"], help="override [controller] kind"
    )
    parser.add_argument(
        "--no-avoidance",
        action="store_true",
        help="plain containment error (collision_avoidance = false)",
    )
    add_safety_switch(parser)
