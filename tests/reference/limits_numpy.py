"""The numpy form before issue 11's kernels: the oracle of tests/unit/test_control_kernels.py.

Command limits and the last-line check on what leaves the control law.

Horizontal acceleration is limited by its norm (direction kept), vertical by separate up/down
bounds (down must stay below g so the autopilot keeps thrust authority). Yaw is commanded to PX4
as a **yaw-rate setpoint** obtained by integrating the law's yaw acceleration: with a rate loop
that tracks its setpoint, psi'' = psi''_cmd, so the yaw channel is the same sliding design as the
others. A saturated axis is reported so its adaptive gain is frozen (anti-windup).
"""

from __future__ import annotations

import numpy as np

from companion.control.settings import CommandLimits


class CommandLimiter:
    """Saturates (k, 4) commands and owns the integrated yaw-rate setpoints."""

    def __init__(self, limits: CommandLimits, agents: int) -> None:
        self.limits = limits
        self._yaw_rate = np.zeros(agents)
        self._primed = np.zeros(agents, dtype=bool)

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Forget the yaw-rate integrator (e.g. after the autopilot left offboard)."""
        if rows is None:
            self._primed[:] = False
        else:
            self._primed[rows] = False

    def apply(self, command: np.ndarray, measured_yaw_rate: np.ndarray, dt: float):
        """-> (saturated command (k, 4), yaw-rate setpoint (k,), saturated mask (k, 4))."""
        lim = self.limits
        out = np.array(command, dtype=float)
        saturated = np.zeros(out.shape, dtype=bool)
        # Anything non-finite (a NaN neighbour state, say) becomes "hover, hold yaw rate".
        bad = ~np.isfinite(out)
        if bad.any():
            out[bad] = 0.0
            saturated |= bad.any(axis=1, keepdims=True)

        horizontal = np.hypot(out[:, 0], out[:, 1])
        over = horizontal > lim.max_acc_xy_m_s2
        if over.any():
            out[over, :2] *= (lim.max_acc_xy_m_s2 / horizontal[over])[:, None]
            saturated[over, :2] = True
        az = np.minimum(np.maximum(out[:, 2], -lim.max_acc_down_m_s2), lim.max_acc_up_m_s2)
        saturated[:, 2] |= az != out[:, 2]
        out[:, 2] = az
        yaw_acc = np.minimum(np.maximum(out[:, 3], -lim.max_yaw_acc_rad_s2), lim.max_yaw_acc_rad_s2)
        saturated[:, 3] |= yaw_acc != out[:, 3]
        out[:, 3] = yaw_acc

        start = ~self._primed & np.isfinite(measured_yaw_rate)
        self._yaw_rate[start] = measured_yaw_rate[start]
        self._primed |= start
        rate = self._yaw_rate + dt * yaw_acc
        clipped = np.minimum(np.maximum(rate, -lim.max_yaw_rate_rad_s), lim.max_yaw_rate_rad_s)
        saturated[:, 3] |= clipped != rate
        self._yaw_rate = np.where(np.isfinite(clipped), clipped, 0.0)
        return out, self._yaw_rate.copy(), saturated
