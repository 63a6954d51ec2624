"""Certified separation: a barrier-function filter on every vehicle's acceleration command.

See ``docs/safety.md`` for the math, the margins and what they assume. ``[safety]`` is read by
:func:`companion.safety_settings.parse_safety_section`.
"""

from companion.control.safety.filter import SafetyFilter, SafetyInfo
from companion.control.safety.settings import FilterKind, SafetySettings

__all__ = ["FilterKind", "SafetyFilter", "SafetyInfo", "SafetySettings"]
