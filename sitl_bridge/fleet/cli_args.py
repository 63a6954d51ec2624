"""Arguments several ``fleet`` subcommands share, so they read and mean the same everywhere.

Imports nothing heavy: ``fleet`` refuses bad arguments before numba, scipy or matplotlib load.
"""

from __future__ import annotations

import argparse
import math


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (NaN, inf, 0 and negatives are one-line errors)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def count(minimum: int):
    """argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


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
