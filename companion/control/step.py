"""One control step, the same in ``fleet sim`` and in every companion: law → filter → broadcast.

Pure (no I/O, no clock). The runners only gather states and deliver what this returns:
``fleet sim`` hands in the whole fleet (``agents`` = every vehicle) and, for the filter, every
state one control step old; a companion hands in its own row and what the mesh delivered. The
pipeline, batched over the controlled agents:

1. the law: :meth:`FormationContainmentController.step`, or, when the runner's degradation policy
   says so, the same law about a held target (``hold``) or with lost follower neighbours assumed
   at their containment points (``decoupled``);
2. on a drone, the last-line check (never NaN, inf or beyond the limits);
3. the safety filter on the heard states (unless ``[safety] filter = "off"``);
4. the command to broadcast: the filtered acceleration with the law's yaw acceleration, which is
   what neighbours feed forward and what their safety model assumes.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.formation_containment import (
    ControlOutput,
    FleetState,
    FormationContainmentController,
)
from companion.control.safety.filter import SafetyFilter, SafetyInfo
from companion.control.settings import CommandLimits


@dataclass(frozen=True)
class StepResult:
    """What one step produced for the controlled agents (k rows)."""

    output: ControlOutput
    """The law's output (desired state, errors, gains, the unfiltered command)."""
    acceleration: np.ndarray
    """(k, 3) acceleration setpoint to deliver, world ENU (after the check and the filter)."""
    yaw_rate: np.ndarray
    """(k,) yaw-rate setpoint to deliver, rad/s."""
    command: np.ndarray
    """(k, 4) what to broadcast: ``acceleration`` and the law's yaw acceleration."""
    safety: SafetyInfo | None
    """What the safety filter did (None without a filter)."""
    replaced: np.ndarray
    """(k,) bool: rows the last-line check replaced by a keep-alive (should stay False)."""


def last_line(
    acceleration: np.ndarray, yaw_rate: np.ndarray, limits: CommandLimits
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Never send NaN, inf or anything beyond the limits: -> (acc (k, 3), yaw rate (k,), replaced).

    A row with anything non-finite becomes the keep-alive (zero acceleration, zero yaw rate).
    """
    acc = np.array(acceleration, dtype=float)
    rate = np.array(yaw_rate, dtype=float)
    replaced = ~(np.isfinite(acc).all(axis=1) & np.isfinite(rate))
    acc[replaced], rate[replaced] = 0.0, 0.0
    for r in range(len(acc)):
        horizontal = float(np.hypot(acc[r, 0], acc[r, 1]))
        if horizontal > limits.max_acc_xy_m_s2:
            acc[r, :2] *= limits.max_acc_xy_m_s2 / horizontal
    acc[:, 2] = np.minimum(np.maximum(acc[:, 2], -limits.max_acc_down_m_s2), limits.max_acc_up_m_s2)
    rate = np.minimum(np.maximum(rate, -limits.max_yaw_rate_rad_s), limits.max_yaw_rate_rad_s)
    return acc, rate, replaced


class ControlStep:
    """The law, the optional last-line check and the optional safety filter, in that order."""

    def __init__(
        self,
        controller: FormationContainmentController,
        safety: SafetyFilter | None,
        *,
        check: bool,
    ) -> None:
        self.controller = controller
        self.safety = safety
        self.check = check
        """Apply :func:`last_line` before the filter (a drone does; ``fleet sim``, whose only
        input is its own plant, does not)."""

    def law(
        self,
        t: float,
        state: FleetState,
        dt: float,
        *,
        hold: np.ndarray | None = None,
        decoupled: Sequence[int] = (),
    ) -> ControlOutput:
        """The nominal law, or the same law about ``hold`` ((k, 4) [x, y, z, yaw] targets)."""
        if hold is not None:
            return self.controller.hold_step(state, hold, dt)
        if decoupled:
            state = self.controller.at_containment_points(state, decoupled)
        return self.controller.step(t, state, dt)

    def command(
        self,
        t: float,
        output: ControlOutput,
        heard: FleetState,
        ages: np.ndarray,
        *,
        landed: np.ndarray | None = None,
        cooperative: np.ndarray | None = None,
    ) -> StepResult:
        """Check and filter the law's ``output`` against ``heard`` (every vehicle, config order).

        ``heard.acceleration`` holds every vehicle's last broadcast command (the own rows' last
        sent ones); ``ages`` (N,) how old each heard state is, s.
        """
        acceleration, yaw_rate = output.acceleration, output.yaw_rate
        replaced = np.zeros(len(acceleration), dtype=bool)
        if self.check:
            acceleration, yaw_rate, replaced = last_line(
                acceleration, yaw_rate, self.controller.section.limits
            )
        info = None
        if self.safety is not None:
            acceleration, info = self.safety.filter(
                t,
                self.controller.agents,
                heard,
                ages,
                acceleration,
                landed=landed,
                cooperative=cooperative,
            )
        command = output.command.copy()
        command[:, :3] = acceleration
        return StepResult(output, acceleration, yaw_rate, command, info, replaced)

    def warm_up(self, n_vehicles: int, dt: float) -> None:
        """Run the law (nominal and hold) and the filter once on copies, so their numba kernels
        compile now and not on the first flying tick: an uncached compile takes seconds, which a
        lockstep bridge punishes by detaching the companion and a real vehicle would spend on
        its last command. The law's adaptive state and the filter's model are left untouched."""
        pipeline = copy.deepcopy(self)
        state = FleetState.zeros(n_vehicles)
        state.position[:, 0] = 10.0 * np.arange(n_vehicles)  # apart: nothing to avoid
        ages = np.zeros(n_vehicles)
        out = pipeline.law(0.0, state, dt)
        pipeline.command(0.0, out, state, ages)
        held = pipeline.law(dt, state, dt, hold=np.zeros((len(pipeline.controller.agents), 4)))
        pipeline.command(dt, held, state, ages, landed=np.zeros(n_vehicles, dtype=bool))
