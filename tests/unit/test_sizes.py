"""No module over 450 lines and no function over 60 in ``companion``, ``sitl_bridge``, ``tools``.

Measured from the source: a module's lines, a function's from its ``def`` (decorators excluded)
to its last line. What is still over the limit is listed below by name with its size now; a
listed entry that has shrunk under the limit, or grown, fails the test, so the lists only
shrink (issue 10). Each entry says who owns its split.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("companion", "sitl_bridge", "tools")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60

ALLOWED_MODULES: dict[str, int] = {}

ALLOWED_FUNCTIONS: dict[str, int] = {}
"""Functions still over the limit, by name and size (empty: keep it so)."""


def _sources() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


def _long_functions(path: Path) -> dict[str, int]:
    tree = ast.parse(path.read_text(), str(path))
    rel = path.relative_to(ROOT).as_posix()
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION_LINES:
                out[f"{rel}::{node.name}"] = length
    return out


def test_the_measure_sees_what_it_must():
    """Guards the measure itself on a known file."""
    assert len(_sources()) > 100
    here = _long_functions(Path(__file__))
    assert here == {}
    sample = ROOT / "tests" / "unit" / "test_imports.py"
    assert sample.exists() and len(sample.read_text().splitlines()) > 50


def test_no_module_over_the_limit():
    found = {}
    for path in _sources():
        n = len(path.read_text().splitlines())
        if n > MAX_MODULE_LINES:
            found[path.relative_to(ROOT).as_posix()] = n
    new = {k: v for k, v in found.items() if k not in ALLOWED_MODULES}
    assert new == {}, f"modules over {MAX_MODULE_LINES} lines: {new}"
    changed = {k: (v, found.get(k)) for k, v in ALLOWED_MODULES.items() if found.get(k) != v}
    assert changed == {}, f"update ALLOWED_MODULES (listed, now): {changed}"


def test_no_function_over_the_limit():
    found = {}
    for path in _sources():
        found |= _long_functions(path)
    new = {k: v for k, v in found.items() if k not in ALLOWED_FUNCTIONS}
    assert new == {}, f"functions over {MAX_FUNCTION_LINES} lines: {new}"
    changed = {k: (v, found.get(k)) for k, v in ALLOWED_FUNCTIONS.items() if found.get(k) != v}
    assert changed == {}, f"update ALLOWED_FUNCTIONS (listed, now): {changed}"
