"""The autopilot's ``time_boot_ms``: only moves a real autopilot makes reach the mission clock.

In SITL the mission clock *is* autopilot time, and in flight it stamps every state, so one
forged LOCAL_POSITION_NED with ``time_boot_ms`` = 0xFFFFFFF0 would end a mission at once. A real
PX4's boot clock only runs forward, at about the rate of wall time, and restarts from zero
only after a reboot (seconds of silence). The rules, for each timed message (LOCAL_POSITION_NED,
ATTITUDE) against the latest time accepted:

- more than ``forward_slack_ms`` + 2 x the wall time since then ahead: rejected
  (``time_forward``); in lockstep the simulation moves one tick per answered state, so this
  bound holds there too;
- more than ``reorder_ms`` behind: rejected (``time_backward``); less is normal (streams are
  stamped at different moments, UDP may reorder), but a message older than the latest of its
  own kind is dropped (``reordered``) so it never replaces a newer state;
- a jump ahead that the next messages confirm (``resync_after`` in a row, each following the
  previous one) is the autopilot's clock after a gap the companion missed (a starved reader,
  a lockstep simulation that ran on): accepted (``time_resync``), not a reboot. A single
  forged time never is;
- when no timed message has been accepted for ``restart_after_s`` (the link timeout: the
  autopilot was silent, or everything it sent was rejected), the next one starts a new
  timeline whatever its time. That is an autopilot reboot (or a clock the companion lost),
  and the flight director fails safe on it: it never flies the mission on that clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class Verdict(Enum):
    ACCEPT = "accept"
    REORDERED = "reordered"
    """Older than the latest message of its kind: must not replace a newer state."""
    FORWARD = "time_forward"
    BACKWARD = "time_backward"
    RESYNC = "time_resync"
    """A jump ahead confirmed by the messages after it: accepted."""
    RESTART = "restart"
    """A new timeline (reboot): accepted, and the flight must fail safe."""


@dataclass(frozen=True)
class ClockRules:
    forward_slack_ms: int = 2000
    """Forward jump always tolerated on top of twice the wall time elapsed."""
    reorder_ms: int = 500
    """How far behind the latest a message may be and still count as reordering."""
    restart_after_s: float = 5.0
    """After this long without an accepted timed message a new timeline may start."""
    resync_after: int = 3
    """Consecutive consistent messages that confirm a jump ahead."""


class BootClock:
    """Tracks the latest accepted ``time_boot_ms`` and judges each new one."""

    def __init__(self, rules: ClockRules | None = None) -> None:
        self.rules = rules or ClockRules()
        self.latest_ms: int | None = None
        self._latest_of: dict[str, int] = {}
        self.accepted_at = -math.inf
        """``time.monotonic()`` when a timed message was last accepted."""
        self.restarts = 0
        self._ahead: tuple[int, int] | None = None
        """(time, count) of the consecutive messages ahead of the accepted clock."""

    def judge(self, time_boot_ms: int, now: float, kind: str = "") -> Verdict:
        """The verdict on one timed message of ``kind`` that arrived at ``now`` (monotonic)."""
        t = int(time_boot_ms)
        latest = self.latest_ms
        elapsed = max(0.0, now - self.accepted_at)
        if latest is None:
            verdict = Verdict.ACCEPT
        elif t - latest > self.rules.forward_slack_ms + 2000.0 * elapsed:
            verdict = Verdict.FORWARD
        elif t < latest - self.rules.reorder_ms:
            verdict = Verdict.BACKWARD
        elif t < self._latest_of.get(kind, t):
            return Verdict.REORDERED
        else:
            verdict = Verdict.ACCEPT
        if verdict is Verdict.FORWARD and self._confirmed_ahead(t):
            verdict = Verdict.RESYNC
        elif verdict in (Verdict.FORWARD, Verdict.BACKWARD):
            if elapsed < self.rules.restart_after_s:
                return verdict
            verdict = Verdict.RESTART
            self.restarts += 1
            latest = None
            self._latest_of.clear()
        self._ahead = None
        self.accepted_at = now
        self.latest_ms = t if latest is None else max(latest, t)
        self._latest_of[kind] = t
        return verdict

    def _confirmed_ahead(self, t: int) -> bool:
        ahead = self._ahead
        follows = ahead is not None and 0 <= t - ahead[0] <= self.rules.forward_slack_ms
        count = ahead[1] + 1 if follows else 1
        self._ahead = (t, count)
        return count >= self.rules.resync_after
