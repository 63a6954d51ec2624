"""Shared start-up of the harnesses: ``python tests/fuzz/fuzz_X.py [libFuzzer args] CORPUS...``."""

from __future__ import annotations

import sys
from collections.abc import Callable

import atheris

INSTRUMENTED = ["companion", "sitl_bridge"]
"""Packages whose bytecode atheris instruments for coverage (imported inside the harness's
``instrument_imports`` block); pymavlink and the standard library are not instrumented."""


def main(one_input: Callable[[bytes], None]) -> None:
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
