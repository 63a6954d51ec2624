"""What ``fleet sim``'s safety filters hear: one shared view, or one per vehicle over a lossy mesh.

By default the whole fleet is filtered in one batched call on one view, every state one tick old
(:class:`SharedView`). With ``[sim] mesh_loss`` > 0 or a ``silent_vehicle``, each vehicle runs
its own filter on what it heard, as a lockstep companion does (:class:`CompanionViews`): a
vehicle's packet of one tick (its state and the command it sent) reaches each other vehicle with
probability 1 - ``mesh_loss``, independently; a lost packet leaves the older state, aged; a dead
companion sends nothing, so its state ages until the filters call it silent (docs/safety.md,
section 5). With no loss and nobody dead the two fly the same run (to the QP solver's last bit,
which differs between its call shapes).
"""

from __future__ import annotations

import numpy as np

from companion.control.formation_containment import ControlOutput, FleetState
from companion.control.safety import SafetyFilter, SafetyInfo
from companion.control.step import ControlStep, StepResult


class SharedView:
    """What every companion hears, for the filter: every state one control step old, aged dt.

    The mesh delivers the previous tick's packets; with fresh states the filter would certify
    less than a real fleet needs and the sim would flatter it (docs/safety.md). On the first
    step it hears the first states. Without a filter nothing is kept.
    """

    def __init__(self, pipeline: ControlStep, n: int, dt: float) -> None:
        self.pipeline = pipeline
        self.state = FleetState.zeros(n)
        self.ages = np.full(n, dt)
        self._enabled = pipeline.safety is not None
        self._first = True

    def command(
        self, t: float, out: ControlOutput, state: FleetState, broadcast: np.ndarray
    ) -> StepResult:
        """This step's commands, filtered on last step's states with last step's broadcasts."""
        if self._enabled:
            if self._first:
                self.state.assign(state)
                self._first = False
            self.state.acceleration[...] = broadcast
        return self.pipeline.command(t, out, self.state, self.ages)

    def after(self, t: float, state: FleetState, command: np.ndarray) -> None:
        """This step's states become what the next step hears."""
        if self._enabled:
            self.state.assign(state)


class CompanionViews:
    """One safety filter per vehicle, each on its own view of a lossy mesh."""

    def __init__(
        self,
        filters: list[SafetyFilter],
        dt: float,
        loss: float,
        rng: np.random.Generator,
        dead: np.ndarray | None = None,
    ) -> None:
        n = len(filters)
        self.filters = filters
        self.dt = dt
        self.loss = loss
        self.rng = rng
        self.dead_from = np.full(n, np.inf) if dead is None else np.asarray(dead, dtype=float)
        """(N,) mission time each vehicle's companion dies (inf: never)."""
        self.views = [FleetState.zeros(n) for _ in range(n)]
        self.stamps = np.zeros((n, n))
        """(receiver, sender): the time of the state each receiver last heard."""
        self._first = True

    def command(
        self, t: float, out: ControlOutput, state: FleetState, broadcast: np.ndarray
    ) -> StepResult:
        """Each live vehicle's filter on its own view; a dead companion's row is the law's (its
        autopilot's setpoint is the runner's business, :mod:`sitl_bridge.fleet.silent`)."""
        n = len(self.filters)
        if self._first:  # the first step hears the first states, as the shared view
            for view in self.views:
                view.assign(state)
                view.acceleration[...] = broadcast
            self.stamps[...] = t - self.dt
            self._first = False
        acceleration = out.acceleration.copy()
        infos = []
        for r in range(n):
            if t >= self.dead_from[r]:
                infos.append(None)
                continue
            u, info = self.filters[r].filter(
                t, [r], self.views[r], t - self.stamps[r], out.acceleration[r : r + 1]
            )
            acceleration[r] = u[0]
            infos.append(info)
        command = out.command.copy()
        command[:, :3] = acceleration
        replaced = np.zeros(n, dtype=bool)
        return StepResult(out, acceleration, out.yaw_rate, command, _joined(t, infos, n), replaced)

    def after(self, t: float, state: FleetState, command: np.ndarray) -> None:
        """This step's packets: each live sender's state and command reach each receiver unless
        lost; a vehicle always knows itself."""
        n = len(self.filters)
        arrives = self.rng.random((n, n)) >= self.loss
        np.fill_diagonal(arrives, True)
        arrives &= (t < self.dead_from)[None, :]
        for r in range(n):
            heard = arrives[r]
            view = self.views[r]
            view.position[heard] = state.position[heard]
            view.velocity[heard] = state.velocity[heard]
            view.yaw[heard] = state.yaw[heard]
            view.yaw_rate[heard] = state.yaw_rate[heard]
            view.acceleration[heard] = command[heard]
            self.stamps[r, heard] = t


def _joined(t: float, infos: list[SafetyInfo | None], n: int) -> SafetyInfo:
    """The per-vehicle infos as one (a dead companion's row: nothing done, nothing considered)."""
    silent = np.zeros(n, dtype=bool)
    for info in infos:
        if info is not None:
            silent |= info.silent
    off, none = np.zeros(1, dtype=bool), np.zeros(1)
    nobody = np.zeros((1, n), dtype=bool)
    idle = SafetyInfo(t, off, none, nobody, off, none + np.inf, none.astype(int), silent)
    rows = [idle if i is None else i for i in infos]
    return SafetyInfo(
        t=float(t),
        intervened=np.concatenate([i.intervened for i in rows]),
        correction=np.concatenate([i.correction for i in rows]),
        active=np.concatenate([i.active for i in rows]),
        infeasible=np.concatenate([i.infeasible for i in rows]),
        min_h=np.concatenate([i.min_h for i in rows]),
        considered=np.concatenate([i.considered for i in rows]),
        silent=silent,
    )
