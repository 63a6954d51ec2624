"""The numpy form before issue 11's kernels: the baseline of tests/bench/bench_speed.py.

``SafetyFilter``: the last step between the control law and the autopilot, on every vehicle.

Pure: no I/O, no clock. Its only memory is the model of every vehicle's acceleration response,
driven by the broadcast commands it is handed, so ``fleet sim``, ``fleet sitl`` and a drone
compute the same command from the same sequence of inputs. A nominal command that already
satisfies every barrier is returned unchanged, bit for bit; otherwise the nearest command inside
the barriers and the limits is returned; when none exists, the documented fallback (within the
limits, the command falling least short of all barriers) is returned and flagged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.formation_containment import FleetState
from companion.control.safety.barrier import Fleet, PairRows
from companion.control.safety.qp import LimitPolytope
from companion.control.safety.settings import SafetySettings
from companion.control.settings import CommandLimits
from tests.reference.lag_numpy import ActuationModel
from tests.reference.safety_numpy import pair_rows

VIOLATION_TOL = 1e-9
"""A row counts as violated by the nominal command only beyond this, m/s^2."""
ACTIVE_TOL = 1e-6
"""A row counts as active (binding) at the output within this, m/s^2 (the QP's tolerance)."""


@dataclass(frozen=True)
class SafetyInfo:
    """What the filter did this step, one row per controlled vehicle (for recorder/telemetry)."""

    t: float
    """Time of the step, s (as given)."""
    intervened: np.ndarray
    """(k,) bool: the command sent differs from the nominal one."""
    correction: np.ndarray
    """(k,) |u - u_nom|, m/s^2."""
    active: np.ndarray
    """(k, N) bool: barrier rows binding (or, after a fallback, violated) at the output."""
    infeasible: np.ndarray
    """(k,) bool: no command satisfied barriers and limits; the least-violation fallback was
    sent."""
    min_h: np.ndarray
    """(k,) smallest predicted barrier value |p|^2 - R^2 over the vehicles considered, m^2."""
    considered: np.ndarray
    """(k,) how many vehicles were in the problem."""
    silent: np.ndarray
    """(N,) bool: vehicles treated as silent obstacles."""


class SafetyFilter:
    """Separation filter for the vehicles ``own`` of a fleet (one on a drone, all in a sim)."""

    def __init__(
        self, settings: SafetySettings, limits: CommandLimits, safety_distance_m: float
    ) -> None:
        self.settings = settings
        self.limits = limits
        self.safety_distance_m = float(safety_distance_m)
        self.polytope = LimitPolytope(limits, settings.polygon_sides)
        largest = np.hypot(
            limits.max_acc_xy_m_s2, max(limits.max_acc_up_m_s2, limits.max_acc_down_m_s2)
        )
        self.command_change_m_s2 = 2.0 * float(largest)
        """How far a heard vehicle's acceleration can move from its broadcast: twice the limit."""
        xy_lag, xy_delay = settings.actuation_lag_s, settings.actuation_delay_s
        self.model = ActuationModel(
            np.array([xy_lag, xy_lag, settings.actuation_lag_z_s]),
            np.array([xy_delay, xy_delay, settings.actuation_delay_z_s]),
        )
        self.last_fleet: Fleet | None = None
        """The snapshot of the last call (diagnostics and tests)."""

    def reset(self) -> None:
        """Forget the actuation model (after offboard was left, or the fleet restarted)."""
        self.model.reset()
        self.last_fleet = None

    def observe(
        self,
        t: float,
        state: FleetState,
        ages: np.ndarray,
        landed: np.ndarray | None = None,
        cooperative: np.ndarray | None = None,
    ) -> Fleet:
        """Advance the actuation model to ``t`` and take the snapshot the rows are built from."""
        n = len(state.yaw)
        command = state.acceleration[:, :3]
        ages = np.asarray(ages, dtype=float)
        self.model.update(t, command)
        flat_p, flat_v = self.model.predicted_state(state.position, state.velocity)
        fresh, lag_error = self._freshness(t, ages)
        if fresh.any():
            prev_p, prev_v = self.model.predicted_state_at_previous(state.position, state.velocity)
            flat_p = np.where(fresh[:, None], prev_p, flat_p)
            flat_v = np.where(fresh[:, None], prev_v, flat_v)
        self.last_fleet = Fleet(
            flat_position=flat_p,
            flat_velocity=flat_v,
            position=state.position,
            velocity=state.velocity,
            command=command,
            ages=np.asarray(ages, dtype=float),
            landed=np.zeros(n, dtype=bool) if landed is None else np.asarray(landed, dtype=bool),
            cooperative=(
                np.ones(n, dtype=bool) if cooperative is None else np.asarray(cooperative, bool)
            ),
            fresh=fresh,
            lag_error=lag_error,
        )
        return self.last_fleet

    _unknown_until = None

    def _freshness(self, t: float, ages: np.ndarray):
        """Issue 12's fresh states, as companion/control/safety/filter.py decides them."""
        n, tol = len(ages), 1e-6
        hold, previous = self.settings.command_hold_s, self.model.previous
        if self._unknown_until is None or len(self._unknown_until) != n or previous is None:
            self._unknown_until = np.full(n, float(t))
            return np.zeros(n, dtype=bool), np.zeros((n, 2))
        t_prev = previous[0]
        known = (ages == 0.0) | ((np.abs(ages - (t - t_prev)) <= tol) & (ages <= hold + tol))
        self._unknown_until = np.where(known, self._unknown_until, float(t))
        lag, theta = float(self.model.lag[0]), float(self.model.delay[0])
        clean = self._unknown_until <= t_prev - float(self.model.delay.max()) + tol
        since = np.maximum(t_prev - self._unknown_until - theta, 0.0)
        error_v = lag * self.command_change_m_s2 * np.exp(-since / lag) if lag else np.zeros(n)
        fresh = known & (ages > 0.0) & clean & (error_v < self.command_change_m_s2 * ages)
        error_v = np.where(fresh, error_v, 0.0)
        return fresh, np.column_stack([error_v, error_v * theta])

    def rows(self, own: Sequence[int] | np.ndarray, fleet: Fleet) -> PairRows:
        """The barrier rows of ``own`` against everyone in ``fleet`` (what :meth:`filter` keeps)."""
        keep_out = self.safety_distance_m + self.settings.margin_m
        own = np.asarray(own, dtype=int)
        return pair_rows(self.settings, keep_out, self.command_change_m_s2, own, fleet)

    def filter(
        self,
        t: float,
        own: Sequence[int] | np.ndarray,
        state: FleetState,
        ages: np.ndarray,
        nominal: np.ndarray,
        *,
        landed: np.ndarray | None = None,
        cooperative: np.ndarray | None = None,
    ) -> tuple[np.ndarray, SafetyInfo]:
        """Safe accelerations (k, 3) for ``own`` given their nominal ones (already limited).

        Call once per control step. ``state`` holds every vehicle as last heard (config order),
        ``state.acceleration`` their last broadcast commands (the own vehicles' last sent ones),
        which drive the actuation model; ``ages`` (N,) how old each state is, s. ``landed`` marks
        vehicles declared landed (no longer obstacles); ``cooperative`` those running this
        filter (default: every vehicle heard).
        """
        own = np.asarray(own, dtype=int)
        nominal = np.asarray(nominal, dtype=float)
        rows = self.rows(own, self.observe(t, state, ages, landed, cooperative))
        a = -rows.normal
        violation = np.einsum("knd,kd->kn", a, nominal) - rows.bound
        violation = np.where(rows.considered, violation, -np.inf)
        out = nominal.copy()
        infeasible = np.zeros(len(own), dtype=bool)
        for r in np.flatnonzero((violation > VIOLATION_TOL).any(axis=1)):
            keep = rows.considered[r]
            speed = float(np.linalg.norm(state.velocity[own[r]]))
            reference = nominal[r] + self._detour(rows.normal[r], violation[r], speed)
            u = self.polytope.solve(reference, a[r, keep], rows.bound[r, keep])
            if u is None:
                infeasible[r] = True
                u = self.polytope.least_violation(reference, a[r, keep], rows.bound[r, keep])
            if u is None:  # not expected: the relaxed problem is always feasible
                worst = int(np.argmax(violation[r]))
                u = self.polytope.longest_along(rows.normal[r, worst])
            out[r] = u
        residual = np.einsum("knd,kd->kn", a, out) - rows.bound
        active = rows.considered & (residual >= -ACTIVE_TOL)
        correction = np.linalg.norm(out - nominal, axis=1)
        info = SafetyInfo(
            t=float(t),
            intervened=correction > 0.0,
            correction=correction,
            active=active,
            infeasible=infeasible,
            min_h=rows.h.min(axis=1) if rows.h.shape[1] else np.full(len(own), np.inf),
            considered=rows.considered.sum(axis=1),
            silent=rows.silent,
        )
        return out, info

    def _detour(self, normal: np.ndarray, violation: np.ndarray, speed: float) -> np.ndarray:
        """The blocked part of the nominal command, turned right of each blocking vehicle.

        Only a stalled vehicle detours (fully at rest, not at all from ``stall_speed_m_s`` up):
        one that still moves is manoeuvring, and sideways pushes would only make it circle.
        """
        stalled = max(0.0, 1.0 - speed / self.settings.stall_speed_m_s)
        if stalled == 0.0 or self.settings.detour_gain == 0.0:
            return np.zeros(3)
        blocked = np.where(violation > VIOLATION_TOL, violation, 0.0)  # (N,) m/s^2
        right = np.stack([normal[:, 1], -normal[:, 0], np.zeros(len(normal))], axis=1)
        norm = np.linalg.norm(right, axis=1, keepdims=True)
        right = np.divide(right, norm, out=np.zeros_like(right), where=norm > 1e-9)
        return stalled * self.settings.detour_gain * (blocked[:, None] * right).sum(axis=0)
