"""A dependency-free progress bar for long runs, drawn only on a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``[#####.....]  45%  t = 45.0 / 100 s`` on stderr, at most 10 redraws a second."""

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0
        self._start = time.monotonic()

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.redraw_s and done < total:
            return
        self._last = now
        frac = 0.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        filled = round(frac * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {self.describe(done, total, frac, now)}")
        self.stream.flush()

    redraw_s = 0.1
    """Least time between two redraws, s."""

    def describe(self, done: float, total: float, frac: float, now: float) -> str:
        """The text after the bar: simulated seconds here; subclasses count other things."""
        return f"{frac * 100:5.1f}%  t = {done:6.1f} / {total:g} s  ({now - self._start:4.1f} s)"

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
