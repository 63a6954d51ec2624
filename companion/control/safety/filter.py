"""``SafetyFilter``: the last step between the control law and the autopilot, on every vehicle.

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
from companion.control.safety.barrier import Fleet, PairRows, fleet_arrays, kernel_parameters
from companion.control.safety.lag import ActuationModel
from companion.control.safety.qp import LimitPolytope
from companion.control.safety.rows_kernel import (
    detour_push,
    filter_rows,
    pair_kernel,
    residuals,
    summary,
)
from companion.control.safety.settings import SafetySettings
from companion.control.settings import CommandLimits

VIOLATION_TOL = 1e-9
"""A row counts as violated by the nominal command only beyond this, m/s^2."""
AGE_TOL = 1e-6
"""A state's age counts as one step (and within the hold) to this, s (sums of floats)."""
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
        self._last: tuple | None = None
        """The fields of :attr:`last_fleet`."""
        self._unknown_until: np.ndarray | None = None
        """(N,) per vehicle, the end of the latest step whose command the model did not know."""
        self._parameters = kernel_parameters(
            settings, self.safety_distance_m + settings.margin_m, self.command_change_m_s2
        )
        self._constants = np.array([settings.command_hold_s, self.command_change_m_s2, AGE_TOL])
        """What :func:`.lag_kernel.observe_step` needs besides the model."""

    def reset(self) -> None:
        """Forget the actuation model (after offboard was left, or the fleet restarted)."""
        self.model.reset()
        self._last = None
        self._unknown_until = None

    @property
    def last_fleet(self) -> Fleet | None:
        """The snapshot of the last call (diagnostics and tests), built when asked for."""
        return None if self._last is None else Fleet(*self._last)

    def observe(
        self,
        t: float,
        state: FleetState,
        ages: np.ndarray,
        landed: np.ndarray | None = None,
        cooperative: np.ndarray | None = None,
    ) -> Fleet:
        """Advance the actuation model to ``t`` and take the snapshot the rows are built from."""
        self._observe(t, state, ages, landed, cooperative)
        return self.last_fleet

    def _observe(self, t, state: FleetState, ages, landed, cooperative) -> tuple:
        """:meth:`observe` without building the :class:`Fleet`: its fields, in field order, as
        the kernels take them (contiguous; copies only where needed)."""
        n = len(state.yaw)
        position = np.ascontiguousarray(state.position, dtype=float)
        velocity = np.ascontiguousarray(state.velocity, dtype=float)
        command = state.acceleration[:, :3]
        ages = np.ascontiguousarray(ages, dtype=float)
        self.model.update(t, command)
        until = self._unknown_until
        if until is None or len(until) != n or self.model.previous is None:  # nothing fresh yet
            flat_p, flat_v = self.model.predicted_state(position, velocity)
            self._unknown_until = np.full(n, float(t))
            fresh, lag_error = np.zeros(n, dtype=bool), np.zeros((n, 2))
        else:
            flat_p, flat_v, fresh, lag_error = self.model.observe(
                position, velocity, ages, until, self._constants
            )
        self._last = (
            flat_p,
            flat_v,
            position,
            velocity,
            np.ascontiguousarray(command, dtype=float),
            ages,
            np.zeros(n, dtype=bool) if landed is None else np.ascontiguousarray(landed, bool),
            np.ones(n, dtype=bool)
            if cooperative is None
            else np.ascontiguousarray(cooperative, bool),
            fresh,
            lag_error,
        )
        return self._last

    def rows(self, own: Sequence[int] | np.ndarray, fleet: Fleet) -> PairRows:
        """The barrier rows of ``own`` against everyone in ``fleet`` (what :meth:`filter` keeps)."""
        own = np.asarray(own, dtype=np.int64)
        return PairRows(*pair_kernel(own, *fleet_arrays(fleet), self._parameters))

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
        own = np.asarray(own, dtype=np.int64)
        nominal = np.ascontiguousarray(nominal, dtype=float)
        fleet = self._observe(t, state, ages, landed, cooperative)
        pairs, violation, blocked, any_blocked, summarised = filter_rows(
            own, *fleet, self._parameters, nominal, VIOLATION_TOL, ACTIVE_TOL
        )
        out = nominal.copy()
        infeasible = np.zeros(len(own), dtype=bool)
        correction, active, min_h, considered = summarised
        rows = PairRows(*pairs)
        if any_blocked:
            for r in np.flatnonzero(blocked):
                out[r] = self._corrected(r, own, state, nominal, rows, violation, infeasible)
            residual = residuals(rows.normal, out, rows.bound, rows.considered)
            correction, active, min_h, considered = summary(
                out, nominal, rows.h, rows.considered, residual, ACTIVE_TOL
            )
        info = SafetyInfo(
            t=float(t),
            intervened=correction > 0.0,
            correction=correction,
            active=active,
            infeasible=infeasible,
            min_h=min_h,
            considered=considered,
            silent=rows.silent,
        )
        return out, info

    def _corrected(self, r, own, state, nominal, rows, violation, infeasible) -> np.ndarray:
        """Row ``r``'s QP: the nearest command inside its barriers and the limits, else the
        least-violation fallback (``infeasible[r]`` set)."""
        keep = rows.considered[r]
        a = -rows.normal[r, keep]
        speed = float(np.linalg.norm(state.velocity[own[r]]))
        reference = nominal[r] + self._detour(rows.normal[r], violation[r], speed)
        u = self.polytope.solve(reference, a, rows.bound[r, keep])
        if u is None:
            infeasible[r] = True
            u = self.polytope.least_violation(reference, a, rows.bound[r, keep])
        if u is None:  # not expected: the relaxed problem is always feasible
            worst = int(np.argmax(violation[r]))
            u = self.polytope.longest_along(rows.normal[r, worst])
        return u

    def _detour(self, normal: np.ndarray, violation: np.ndarray, speed: float) -> np.ndarray:
        """The blocked part of the nominal command, turned right of each blocking vehicle.

        Only a stalled vehicle detours (fully at rest, not at all from ``stall_speed_m_s`` up):
        one that still moves is manoeuvring, and sideways pushes would only make it circle.
        """
        stalled = max(0.0, 1.0 - speed / self.settings.stall_speed_m_s)
        if stalled == 0.0 or self.settings.detour_gain == 0.0:
            return np.zeros(3)
        return stalled * self.settings.detour_gain * detour_push(normal, violation, VIOLATION_TOL)
