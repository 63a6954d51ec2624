"""Per-sender sliding replay window over sequence numbers (the IPsec/DTLS anti-replay scheme).

A window of ``size`` sequence numbers ending at the highest accepted one: newer numbers slide it
forward, numbers inside it are accepted once, numbers below it are refused. Reordering by less
than the window (a jittery link, the delay stage) therefore costs nothing, while a recorded
packet played back is refused for ever.
"""

from __future__ import annotations

from companion.mesh.packet import DropReason


class ReplayWindow:
    """Which of the last ``size`` sequence numbers of one sender were already accepted."""

    __slots__ = ("_full", "mask", "size", "top")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError("replay window must hold at least one sequence number")
        self.size = size
        self._full = (1 << size) - 1
        self.top: int | None = None
        """Highest accepted sequence number (None before the first)."""
        self.mask = 0
        """Bit k set: sequence number top - k was accepted."""

    def check(self, seq: int) -> DropReason | None:
        """None if ``seq`` would be accepted; does not change the window."""
        top = self.top
        if top is None or seq > top:
            return None
        offset = top - seq
        if offset >= self.size:
            return DropReason.WINDOW
        if (self.mask >> offset) & 1:
            return DropReason.REPLAY
        return None

    def commit(self, seq: int) -> None:
        """Mark ``seq`` accepted (call only after :meth:`check` passed)."""
        top = self.top
        if top is None:
            self.top, self.mask = seq, 1
        elif seq > top:
            shift = seq - top
            self.mask = ((self.mask << shift) | 1) & self._full if shift < self.size else 1
            self.top = seq
        else:
            self.mask |= 1 << (top - seq)

    def reset(self, seq: int) -> None:
        """Start over at ``seq`` (the sender restarted with a lower sequence)."""
        self.top, self.mask = seq, 1
