"""Command limits and the last-line check on what leaves the control law.

Horizontal acceleration is limited by its norm (direction kept), vertical by separate up/down
bounds (down must stay below g so the autopilot keeps thrust authority). Yaw is commanded to PX4
as a **yaw-rate setpoint** obtained by integrating the law's yaw acceleration: with a rate loop
that tracks its setpoint, psi'' = psi''_cmd, so the yaw channel is the same sliding design as the
others. A saturated axis is reported so its adaptive gain is frozen (anti-windup).
"""

from __future__ import annotations

import numpy as np

from companion.control.law_kernel import limit
from companion.control.settings import CommandLimits


class CommandLimiter:
    """Saturates (k, 4) commands and owns the integrated yaw-rate setpoints."""

    def __init__(self, limits: CommandLimits, agents: int) -> None:
        self.limits = limits
        self._yaw_rate = np.zeros(agents)
        self._primed = np.zeros(agents, dtype=bool)
        self._bounds = np.array(
            [
                limits.max_acc_xy_m_s2,
                limits.max_acc_up_m_s2,
                limits.max_acc_down_m_s2,
                limits.max_yaw_acc_rad_s2,
                limits.max_yaw_rate_rad_s,
            ]
        )

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget the yaw-rate integrator (e.g. after the autopilot left offboard)."""
        if rows is None:
            self._primed[:] = False
        else:
            self._primed[rows] = False

    def apply(self, command: np.ndarray, measured_yaw_rate: np.ndarray, dt: float):
        """-> (saturated command (k, 4), yaw-rate setpoint (k,), saturated mask (k, 4)).

        Anything non-finite (a NaN neighbour state, say) becomes "hover, hold yaw rate" and
        marks its row saturated; the horizontal norm, the vertical bounds, the yaw acceleration
        and the integrated yaw rate are clipped (compiled: :func:`.law_kernel.limit`).
        """
        out, saturated = limit(
            np.ascontiguousarray(command, dtype=float),
            self._yaw_rate,
            self._primed,
            np.ascontiguousarray(measured_yaw_rate, dtype=float),
            float(dt),
            self._bounds,
        )
        return out, self._yaw_rate.copy(), saturated
