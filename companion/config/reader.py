"""Typed reads from parsed TOML tables, each failure one line that names the offending key.

Field engineers edit these files by hand on a laptop in a field; the error has to say *which*
key is wrong and *why* in words, never a traceback.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any, NoReturn

from companion.errors import ConfigError

__all__ = ["ConfigError", "TableReader"]


_MISSING = object()


class TableReader:
    """Reads one TOML table, remembering where it is so every error names the full key.

    Call :meth:`done` after the last read: any key that was never read is a typo or a key this
    version does not know, and both deserve an error rather than silent ignoring.
    """

    def __init__(self, table: Any, path: str) -> None:
        if not isinstance(table, Mapping):
            raise ConfigError(f"{path or 'the file'}: expected a table, got {_kind(table)}")
        self._table = table
        self._path = path
        self._read: set[str] = set()

    # -- plumbing -------------------------------------------------------------------------

    def key(self, name: str) -> str:
        """Full dotted name of a key in this table, for messages."""
        return f"{self._path}.{name}" if self._path else name

    def fail(self, name: str, message: str) -> NoReturn:
        raise ConfigError(f"{self.key(name)}: {message}")

    def has(self, name: str) -> bool:
        return name in self._table

    def names(self) -> tuple[str, ...]:
        """Every key of the table, for tables whose keys are data (names, ids)."""
        return tuple(str(k) for k in self._table)

    def _get(self, name: str, default: Any) -> Any:
        self._read.add(name)
        if name in self._table:
            return self._table[name]
        if default is _MISSING:
            self.fail(name, "missing (required)")
        return default

    def done(self) -> None:
        unknown = sorted(set(self._table) - self._read)
        if unknown:
            known = ", ".join(sorted(self._read)) or "none"
            raise ConfigError(f"{self.key(unknown[0])}: unknown key (known here: {known})")

    # -- scalars --------------------------------------------------------------------------

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        non_negative: bool = False,
        minimum: float | None = None,
        maximum: float | None = None,
    ) -> float:
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return self._check_number(name, value, positive, non_negative, minimum, maximum)

    def _check_number(self, name, value, positive, non_negative, minimum, maximum) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"expected a number, got {_kind(value)}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(name, f"must be finite, got {value}")
        if positive and value <= 0.0:
            self.fail(name, f"must be > 0, got {value:g}")
        if non_negative and value < 0.0:
            self.fail(name, f"must be >= 0, got {value:g}")
        if minimum is not None and value < minimum:
            self.fail(name, f"must be >= {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            self.fail(name, f"must be <= {maximum:g}, got {value:g}")
        return value

    def integer(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        minimum: int | None = None,
        maximum: int | None = None,
    ) -> int:
        value = self._get(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"expected an integer, got {_kind(value)}")
        if minimum is not None and value < minimum:
            self.fail(name, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            self.fail(name, f"must be <= {maximum}, got {value}")
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self._get(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"expected true or false, got {_kind(value)}")
        return value

    def string(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        choices: Iterable[str] | None = None,
        non_empty: bool = True,
    ) -> str:
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, str):
            self.fail(name, f"expected a string, got {_kind(value)}")
        if non_empty and not value.strip():
            self.fail(name, "must not be empty")
        if choices is not None:
            allowed = tuple(choices)
            if value not in allowed:
                self.fail(
                    name, f"must be one of {', '.join(repr(c) for c in allowed)}, got {value!r}"
                )
        return value

    def vector(
        self,
        name: str,
        length: int | Iterable[int],
        default: Any = _MISSING,
        *,
        positive: bool = False,
        non_negative: bool = False,
    ) -> tuple[float, ...]:
        """A list of numbers of a given length (or one of several lengths)."""
        lengths = (length,) if isinstance(length, int) else tuple(length)
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        return self._vector_value(name, value, lengths, positive, non_negative)

    def _vector_value(self, name, value, lengths, positive, non_negative) -> tuple[float, ...]:
        if not isinstance(value, list | tuple):
            self.fail(name, f"expected a list of {_lengths(lengths)} numbers, got {_kind(value)}")
        if len(value) not in lengths:
            self.fail(name, f"expected {_lengths(lengths)} numbers, got {len(value)}")
        return tuple(
            self._check_number(f"{name}[{i}]", v, positive, non_negative, None, None)
            for i, v in enumerate(value)
        )

    def per_axis(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        non_negative: bool = False,
    ) -> tuple[float, float, float, float]:
        """A gain given once for every axis or as [x, y, z, yaw]."""
        value = self._get(name, default)
        if isinstance(value, list | tuple):
            return self._vector_value(name, value, (4,), positive, non_negative)  # type: ignore[return-value]
        scalar = self._check_number(name, value, positive, non_negative, None, None)
        return (scalar, scalar, scalar, scalar)

    def string_list(self, name: str, default: Any = _MISSING) -> tuple[str, ...]:
        value = self._get(name, default)
        if not isinstance(value, list | tuple):
            self.fail(name, f"expected a list of strings, got {_kind(value)}")
        for i, item in enumerate(value):
            if not isinstance(item, str) or not item.strip():
                self.fail(f"{name}[{i}]", f"expected a non-empty string, got {_kind(item)}")
        return tuple(value)

    # -- nesting --------------------------------------------------------------------------

    def table(self, name: str, *, required: bool = False) -> TableReader:
        value = self._get(name, _MISSING if required else {})
        return TableReader(value, self.key(name))

    def table_list(self, name: str, *, required: bool = False) -> list[TableReader]:
        value = self._get(name, _MISSING if required else [])
        if not isinstance(value, list):
            self.fail(
                name, f"expected an array of tables ([[{self.key(name)}]]), got {_kind(value)}"
            )
        return [TableReader(item, f"{self.key(name)}[{i}]") for i, item in enumerate(value)]

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        return self._get(name, default)


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, int | float):
        return f"number {value!r}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__


def _lengths(lengths: tuple[int, ...]) -> str:
    return " or ".join(str(n) for n in lengths)
