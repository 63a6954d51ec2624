"""What the autopilot is asked for, so that the vehicle accelerates as the law intends.

The law and the safety filter reason about the vehicle's acceleration. An airframe with linear
drag (PX4 SIH: ``SIH_KDV`` / ``SIH_MASS`` = 1 /s in every axis) accelerates by the setpoint
*minus* drag × velocity, which the law would otherwise fight as a disturbance through PX4's
0.25 s response (measured by ``tools/identify_response.py``): at the mission's 0.9 m/s that is
0.9 m/s², more than the paper's adaptive gain reaches. The setpoint adds the known drag back.
Pure: no I/O.
"""

from __future__ import annotations

import numpy as np

from companion.control.settings import CommandLimits


def drag_compensated(
    acceleration: np.ndarray,
    velocity: np.ndarray,
    drag_per_s: tuple[float, float, float],
    limits: CommandLimits,
) -> np.ndarray:
    """(3,) setpoint = ``acceleration`` + drag × ``velocity``, then held within ``limits``
    (horizontal norm, up, down), so compensation never asks beyond what the law may."""
    out = np.asarray(acceleration, dtype=float) + np.asarray(drag_per_s) * np.asarray(velocity)
    horizontal = float(np.hypot(out[0], out[1]))
    if horizontal > limits.max_acc_xy_m_s2:
        out[:2] *= limits.max_acc_xy_m_s2 / horizontal
    out[2] = min(max(out[2], -limits.max_acc_down_m_s2), limits.max_acc_up_m_s2)
    return out
