"""The autopilot's acceleration response, and the state that turns it back into a double integrator.

Model per axis: the actual acceleration a follows the command u after a dead time theta through a
first-order lag T, a' = (u(t - theta) - a) / T. Then y = p + T v obeys y'' = u(t - theta) exactly,
and its value theta ahead, predicted from the commands already sent during the last theta
seconds, is a plain double integrator driven by the command chosen now. Barriers on that
predicted (y, y') see the command act at once, with neither lag nor delay left to cover by
margins. Actual accelerations are not on the mesh, so :class:`ActuationModel` estimates them for
every vehicle from the commands it broadcasts (the own vehicle's included), as the autopilot
responds to them.
"""

from __future__ import annotations

import numpy as np

from companion.control.safety.lag_kernel import (
    advance,
    count_at_or_before,
    finite_commands,
    first_order_gain,
    lag_step,
    observe_step,
    predicted,
)

TIME_TOL = 1e-9
"""Times this close count as equal (step times are sums of floats)."""
RING = 256
"""Commands kept before the buffer is compacted (the live window is delay / step + 1 of them)."""


class ActuationModel:
    """Every vehicle's estimated acceleration and recent commands, advanced once per step."""

    def __init__(self, lag_s: np.ndarray, delay_s: np.ndarray) -> None:
        self.lag = np.asarray(lag_s, dtype=float)
        """(3,) first-order time constant T per axis (x, y, z), s."""
        self.delay = np.asarray(delay_s, dtype=float)
        """(3,) dead time theta per axis, s."""
        self.estimate: np.ndarray | None = None
        """(N, 3) estimated actual accelerations, None before the first update."""
        self._start_buf = np.zeros(0)  # ring of command start times, oldest first in [lo, hi)
        self._command_buf = np.zeros((0, 0, 3))
        self._lo = self._hi = 0
        self._t = 0.0
        self.previous: tuple[float, np.ndarray] | None = None
        """(time, estimate) of the update before the last one, None until there is one: what a
        state stamped then is predicted from (:meth:`predicted_state_at_previous`)."""

    def reset(self) -> None:
        """Forget everything: the next update assumes every vehicle in steady state."""
        self.estimate = None
        self.previous = None
        self._lo = self._hi = 0

    def update(self, t: float, commands: np.ndarray) -> None:
        """Advance to ``t``; ``commands`` (N, 3): what each vehicle sent since the last update."""
        estimate = self.estimate
        if (
            estimate is None
            or estimate.shape[0] != len(commands)
            or t < self._t
            or self._hi == len(self._start_buf)
        ):
            self._restart_or_compact(t, commands)
            return
        self.previous = (self._t, estimate)
        self.estimate, self._lo, self._hi = advance(
            commands,
            estimate,
            self._start_buf,
            self._command_buf,
            self._lo,
            self._hi,
            self._t,
            float(t),
            self.lag,
            self.delay,
            TIME_TOL,
        )
        self._t = float(t)

    def _restart_or_compact(self, t: float, commands: np.ndarray) -> None:
        """:meth:`update` on the first step, after a reset or a restart, or with the ring full."""
        u = finite_commands(commands)
        if self.estimate is None or self.estimate.shape != u.shape or t < self._t:
            self.estimate = u.copy()
            self._start_buf = np.zeros(RING)
            self._command_buf = np.zeros((RING, *u.shape))
            self._start_buf[0], self._command_buf[0] = t - float(self.delay.max()) - 1.0, u
            self._lo, self._hi = 0, 1
            self._t = float(t)
            self.previous = None
            return
        horizon = self._t - float(self.delay.max())  # the oldest moment still needed below
        drop = count_at_or_before(self._starts, horizon + TIME_TOL) - 1
        self._lo += max(0, drop)
        if self._hi == len(self._start_buf):  # full: move the live window to the front
            live = self._hi - self._lo
            size = len(self._start_buf) * (2 if 2 * live > len(self._start_buf) else 1)
            starts, commands = np.zeros(size), np.zeros((size, *u.shape))
            starts[:live] = self._start_buf[self._lo : self._hi]
            commands[:live] = self._command_buf[self._lo : self._hi]
            self._start_buf, self._command_buf = starts, commands
            self._lo, self._hi = 0, live
        self._start_buf[self._hi], self._command_buf[self._hi] = self._t, u
        self._hi += 1
        # What reached the autopilot a dead time ago drives the lag.
        gain = first_order_gain(self.lag, float(t - self._t))
        self.previous = (self._t, self.estimate)
        self.estimate = lag_step(
            self.estimate, self._starts, self._commands, self._t, self.delay, gain, TIME_TOL
        )
        self._t = float(t)

    @property
    def _starts(self) -> np.ndarray:
        return self._start_buf[self._lo : self._hi]

    @property
    def _commands(self) -> np.ndarray:
        """(H, N, 3) the commands sent since the oldest moment still needed."""
        return self._command_buf[self._lo : self._hi]

    def predicted_state_at_previous(self, position: np.ndarray, velocity: np.ndarray) -> tuple:
        """(y, y') theta ahead of the previous update, for states stamped then (None before).

        The buffer still holds the commands a dead time before it (compaction keeps the one in
        force then), so this is :meth:`predicted_state` evaluated one step earlier.
        """
        if self.previous is None:
            return None
        t_prev, acc = self.previous
        return self._predicted_at(position, velocity, acc, t_prev)

    def predicted_state(self, position: np.ndarray, velocity: np.ndarray) -> tuple:
        """(y, y') of every vehicle theta ahead, from the commands already in the pipe.

        y = p + T v, y' = v + T a, then each past command adds what it still has to act:
        a command sent at s acts at s + theta, i.e. for the last (t - s) of the horizon.
        """
        acc = self.estimate if self.estimate is not None else np.zeros_like(velocity)
        return self._predicted_at(position, velocity, acc, self._t)

    def observe(self, position, velocity, ages, until, constants) -> tuple:
        """The safety filter's snapshot after an update with a previous one (compiled:
        :func:`.lag_kernel.observe_step`) -> (y, y', fresh, lag_error); ``until`` is updated."""
        t_prev, previous = self.previous
        return observe_step(
            self._t,
            t_prev,
            position,
            velocity,
            self.estimate,
            previous,
            self.lag,
            self.delay,
            self._starts,
            self._commands,
            ages,
            until,
            constants,
        )

    def _predicted_at(self, position, velocity, acc, t: float) -> tuple:
        """The compiled prediction at time ``t`` from the commands in the pipe."""
        return predicted(
            np.ascontiguousarray(position, dtype=float),
            np.ascontiguousarray(velocity, dtype=float),
            np.ascontiguousarray(acc, dtype=float),
            self.lag,
            self.delay,
            self._starts,
            self._commands,
            t,
        )
