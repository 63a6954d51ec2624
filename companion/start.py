"""The fleet's start, agreed over the mesh (``[link] start = "fleet"``).

Two stages, each a rule every vehicle evaluates on the same inputs, so no vehicle has to
propose and none can disagree:

1. Each companion, once set up, streaming and in OFFBOARD (disarmed), broadcasts READY with the
   fleet time it became ready. When every vehicle's READY time is known, each arms at
   ``max(ready) + arm_settle_s`` (or at once if it learns that late).
2. Each armed companion broadcasts PRIMED with the fleet time its arming was confirmed. Mission
   time 0 is ``max(primed) + start_lead_s``. Nobody is armed-late by construction: the start
   waits for the slowest autopilot, however slow its commander.

Times are fleet time (Unix) in integer microseconds, so that under lockstep every vehicle
computes the very same instant from the same announcements (docs/lockstep.md).
"""

from __future__ import annotations

from collections.abc import Sequence


def agreed_us(times_us: Sequence[int | None], lead_s: float) -> int | None:
    """``max(times) + lead`` once every vehicle's time is known, else None."""
    if not times_us or any(t is None for t in times_us):
        return None
    return max(t for t in times_us if t is not None) + round(lead_s * 1e6)


def missing(times_us: Sequence[int | None], ids: Sequence[str]) -> list[str]:
    """Ids of the vehicles not heard yet (for the operator's one line)."""
    return [vid for vid, t in zip(ids, times_us, strict=True) if t is None]


def to_wire(t_us: int) -> float:
    """A fleet time as the packet's f64 seconds (exact to the µs near 2026: ulp 0.24 µs)."""
    return t_us / 1e6


def from_wire(t_s: float) -> int:
    return round(t_s * 1e6)
