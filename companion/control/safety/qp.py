"""The filter's small QP: the nearest command to the nominal one inside barrier rows and limits.

    minimise |u - u_nom|^2   subject to   A u <= b (barriers),   u in the limit polytope

Three unknowns and a few dozen rows: daqp (a dual active-set solver written for embedded MPC,
no allocation after set-up) solves it in a few microseconds. The horizontal acceleration circle
becomes an inscribed regular polygon, so every QP solution is inside the true limits.

When barriers and limits admit no command, :meth:`LimitPolytope.least_violation` keeps the
limits hard and minimises the squared shortfall over all barrier rows (each slack in m/s^2),
with a tiny pull to the nominal command to make the answer unique.
"""

from __future__ import annotations

import daqp
import numpy as np

from companion.control.settings import CommandLimits

_NO_BOUND = -1e30
_H = np.eye(3)
NOMINAL_WEIGHT = 1e-4
"""Weight of |u - u_nom|^2 against the squared shortfalls in the least-violation fallback."""


class LimitPolytope:
    """Command limits as QP rows, plus the exact limit tests the fallback and tests use."""

    def __init__(self, limits: CommandLimits, sides: int) -> None:
        self.limits = limits
        angles = 2.0 * np.pi * np.arange(sides) / sides
        self.rows = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(sides)])
        self.offsets = np.full(sides, limits.max_acc_xy_m_s2 * np.cos(np.pi / sides))
        xy = limits.max_acc_xy_m_s2
        self._upper = np.array([xy, xy, limits.max_acc_up_m_s2])
        self._lower = np.array([-xy, -xy, -limits.max_acc_down_m_s2])

    def contains(self, u: np.ndarray, tol: float = 1e-9) -> bool:
        """The true limits: horizontal norm and vertical up/down bounds."""
        lim = self.limits
        return bool(
            np.hypot(u[0], u[1]) <= lim.max_acc_xy_m_s2 + tol
            and -lim.max_acc_down_m_s2 - tol <= u[2] <= lim.max_acc_up_m_s2 + tol
        )

    def longest_along(self, direction: np.ndarray) -> np.ndarray:
        """The largest multiple of a unit ``direction`` inside the true limits."""
        lim = self.limits
        scale = np.inf
        horizontal = float(np.hypot(direction[0], direction[1]))
        if horizontal > 1e-12:
            scale = lim.max_acc_xy_m_s2 / horizontal
        if direction[2] > 1e-12:
            scale = min(scale, lim.max_acc_up_m_s2 / direction[2])
        elif direction[2] < -1e-12:
            scale = min(scale, lim.max_acc_down_m_s2 / -direction[2])
        return direction * (0.0 if not np.isfinite(scale) else scale)

    def solve(self, nominal: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The QP's solution, or None when barriers and limits admit no command."""
        rows = np.vstack([a, self.rows])
        upper = np.concatenate([self._upper, b, self.offsets])
        lower = np.concatenate([self._lower, np.full(len(rows), _NO_BOUND)])
        sense = np.zeros(len(upper), dtype=np.int32)
        x, _, flag, _ = daqp.solve(_H, -np.asarray(nominal, dtype=float), rows, upper, lower, sense)
        if flag != 1:
            return None
        return np.asarray(x, dtype=float)

    def least_violation(self, nominal: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Inside the limits, the command that falls least short of the rows (squared sum)."""
        m = len(b)
        hessian = np.diag(np.concatenate([np.full(3, NOMINAL_WEIGHT), np.ones(m)]))
        cost = np.concatenate([-NOMINAL_WEIGHT * np.asarray(nominal, dtype=float), np.zeros(m)])
        rows = np.block(
            [[a, -np.eye(m)], [self.rows, np.zeros((len(self.rows), m))]]
        )  # A u - s <= b, polygon rows on u only
        upper = np.concatenate([self._upper, np.full(m, np.inf), b, self.offsets])
        lower = np.concatenate(
            [self._lower, np.zeros(m), np.full(len(rows), _NO_BOUND)]
        )  # bounds: limits on u, s >= 0
        upper[3 : 3 + m] = 1e30
        sense = np.zeros(len(upper), dtype=np.int32)
        x, _, flag, _ = daqp.solve(hessian, cost, rows, upper, lower, sense)
        if flag != 1:
            return None
        return np.asarray(x[:3], dtype=float)
