"""Positions kept continuous across the autopilot's estimator resets.

PX4's EKF resets its position when it changes or restarts an aiding source: on PX4 SIH, baro
height fusion stopped for 2 s at take-off and restarted with a 1.35 m height reset, after which
the local z stayed 1.0-1.1 m off SIH's truth for the whole flight (PX4's own log:
``vehicle_local_position.delta_z``). The vehicle did not move; its estimate's origin did. PX4's
own controllers shift their setpoints by ``delta_z``/``delta_xy``, but LOCAL_POSITION_NED carries
no reset counter, so the companion detects a reset as a step that the reported velocity cannot
explain and moves its local frame by it. Pure: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RESET_STEP_M = 0.25
"""A position step this far (any axis) beyond what the velocity explains is a reset. At 50 Hz a
flying vehicle's samples agree with their velocity to a few cm; a 0.2 s gap at 4 m/s² leaves
8 cm."""
MAX_GAP_S = 0.2
"""Samples further apart than this are not compared (a step could be real motion)."""


@dataclass
class ResetDetector:
    """Feed it every LOCAL_POSITION_NED; it returns the step (NED) of a reset, else None."""

    step_m: float = RESET_STEP_M
    max_gap_s: float = MAX_GAP_S
    resets: int = 0
    """Resets detected so far."""
    _last: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, t_s: float, position_ned: np.ndarray, velocity_ned: np.ndarray):
        """The reset's position step (3,) NED, or None when the sample follows the last one."""
        last, self._last = self._last, (t_s, position_ned.copy(), velocity_ned.copy())
        if last is None:
            return None
        dt = t_s - last[0]
        if not 0.0 < dt <= self.max_gap_s:
            return None
        predicted = last[1] + 0.5 * (last[2] + velocity_ned) * dt
        step = position_ned - predicted
        if np.max(np.abs(step)) <= self.step_m:
            return None
        self.resets += 1
        return step

    def forget(self) -> None:
        """Start afresh (the frame was replaced, or the autopilot rebooted)."""
        self._last = None
