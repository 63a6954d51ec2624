"""A minimal TOML writer for the fleet files the harness and a sweep save (stdlib only reads TOML).

Covers what fleet files contain: tables, arrays of tables, inline tables inside arrays of tables,
strings, booleans, integers, floats (``repr`` round-trips exactly, so a replay reads back the
very numbers a run used) and arrays of those.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def dumps(data: Mapping, header: str = "") -> str:
    """TOML text of ``data``; ``header`` lines are written first as comments."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _table(lines, [], data)
    return "\n".join(lines).strip() + "\n"


def _key(name: str) -> str:
    return name if _BARE.match(name) else json.dumps(name)


def _is_table_array(value) -> bool:
    return (
        isinstance(value, list | tuple)
        and bool(value)
        and all(isinstance(v, Mapping) for v in value)
    )


def _table(lines: list[str], path: list[str], table: Mapping) -> None:
    subtables = []
    for name, value in table.items():
        if isinstance(value, Mapping) or _is_table_array(value):
            subtables.append((name, value))
        else:
            lines.append(f"{_key(name)} = {_value(value)}")
    for name, value in subtables:
        full = ".".join(_key(p) for p in [*path, name])
        items = value if _is_table_array(value) else [value]
        brackets = ("[[", "]]") if _is_table_array(value) else ("[", "]")
        for item in items:
            lines += ["", f"{brackets[0]}{full}{brackets[1]}"]
            _table(lines, [*path, name], item)


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
