"""A seeded delay stage for the receive path: fixed delay plus uniform jitter, per datagram.

Emulation only. This machine's kernel has no netem qdisc, so delay is added in user space after
the socket; real loss, bandwidth limits and queueing come from nftables/tc (netem) on a kernel
that has them, in a later issue. Each datagram draws its own delay, so jitter reorders packets
the way a real network does; the replay window absorbs that.
"""

from __future__ import annotations

import random


class DelayStage:
    """Draws per-datagram delays in seconds from delay_ms ± U(jitter_ms), reproducibly."""

    def __init__(self, delay_ms: float, jitter_ms: float, seed: int) -> None:
        if delay_ms < 0.0 or not 0.0 <= jitter_ms <= delay_ms:
            raise ValueError("need delay_ms >= 0 and 0 <= jitter_ms <= delay_ms")
        self.delay_s = delay_ms / 1000.0
        self.jitter_s = jitter_ms / 1000.0
        self._rng = random.Random(seed)

    @property
    def active(self) -> bool:
        return self.delay_s > 0.0

    def sample(self) -> float:
        if not self.jitter_s:
            return self.delay_s
        return self.delay_s + self._rng.uniform(-self.jitter_s, self.jitter_s)
