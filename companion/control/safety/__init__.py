"""Certified separation: a barrier-function filter on every vehicle's acceleration command.

See ``docs/safety.md`` for the math, the margins and what they assume. ``[safety]`` is read by
:func:`companion.safety_settings.parse_safety_section`.
"""

from companion.control.safety.filter import SafetyFilter, SafetyInfo
from companion.control.safety.settings import FilterKind, SafetySettings

__all__ = ["FilterKind", "SafetyFilter", "SafetyInfo", "SafetySettings"]


def __getattr__(name: str):
    """The parser's old path, kept only for ``sitl_bridge/fleet/sitl_score.py`` (edited elsewhere
    this session); delete with its entry in tests/unit/test_imports.py once that file moved."""
    if name == "parse_safety_section":
        from companion.safety_settings import parse_safety_section

        return parse_safety_section
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
