"""The flight director's phases and the errors that end its sequence (:mod:`companion.flight`)."""

from __future__ import annotations

from enum import StrEnum


class FlightPhase(StrEnum):
    CONNECTING = "connecting"
    PREFLIGHT = "preflight"
    WAITING_START = "waiting_start"
    ARMING = "arming"
    FLYING = "flying"
    HOLDING = "holding"
    LANDING = "landing"
    AUTOPILOT = "autopilot"
    """The autopilot left OFFBOARD on its own (failsafe, RC): the companion stops commanding."""
    DONE = "done"


class FlightError(RuntimeError):
    """The sequence cannot go on (one line, for the operator)."""


class FrameMismatch(FlightError):
    """The autopilot's home disagrees with the fleet file beyond the tolerance."""


class TakeoverRefused(FlightError):
    """The autopilot is already armed: a (re)started companion must not restart a mission."""
