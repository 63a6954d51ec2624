"""The numpy form before issue 11's kernels: the oracle of tests/unit/test_control_kernels.py.

Formation tracking for leaders and collision-avoiding containment for followers.

One class serves every runner: the in-process simulator controls the whole fleet with it, a
companion controls one vehicle (``agents=[own index]``) from what it hears on the mesh. Both hand
in a :class:`FleetState` of every vehicle in config order, so the math cannot differ.

Leaders (control-math note):      xi''_cmd = xi''_d + lambda e' - u(sigma),  sigma = e' + lambda e
Followers, expanded error:        e_ac = (I + L_N) e_c
    xi''_cmd,i = xi''_dc,i + [lambda e'_ac,i - u_i - sum_j a_ij (xi''_dc,j - xi''_j)] / (1 + d_i)
With avoidance off, e_ac = e_c and the division disappears (the paper's Figs. 8a/9a).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.graph import InteractionGraph
from companion.control.mission import Mission
from companion.control.settings import (
    ControllerKind,
    ControllerSection,
    NeighbourFeedforward,
)
from companion.frames import wrap
from tests.reference.limits_numpy import CommandLimiter
from tests.reference.sliding_numpy import SlidingLaw, make_law


@dataclass
class FleetState:
    """What a controller knows about every vehicle, config order, world ENU.

    ``acceleration`` holds the last command each vehicle broadcast ([ax, ay, az, yaw'']); it is
    only read by followers when ``neighbour_feedforward = "broadcast"``.
    """

    position: np.ndarray
    """(N, 3) m."""
    velocity: np.ndarray
    """(N, 3) m/s."""
    yaw: np.ndarray
    """(N,) rad."""
    yaw_rate: np.ndarray
    """(N,) rad/s."""
    acceleration: np.ndarray
    """(N, 4) broadcast commands."""

    @classmethod
    def zeros(cls, n: int) -> FleetState:
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.zeros((n, 4)))

    def copy(self) -> FleetState:
        return FleetState(*(np.array(a, dtype=float) for a in self._arrays()))

    def assign(self, other: FleetState) -> None:
        """Copy ``other`` into these arrays in place (a buffer reused every step)."""
        for mine, theirs in zip(self._arrays(), other._arrays(), strict=True):
            mine[...] = theirs

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.position, self.velocity, self.yaw, self.yaw_rate, self.acceleration)


@dataclass
class ControlOutput:
    """The command for each controlled agent plus everything a recorder wants to keep."""

    acceleration: np.ndarray
    """(k, 3) world ENU acceleration setpoint (gravity excluded: zero means hover)."""
    yaw_rate: np.ndarray
    """(k,) yaw-rate setpoint, rad/s about up."""
    command: np.ndarray
    """(k, 4) saturated xi''_cmd [ax, ay, az, yaw'']."""
    desired: np.ndarray
    """(k, 4) desired state (xi_d for leaders, xi_dc for followers)."""
    error: np.ndarray
    """(k, 4) tracking error e (leaders) or containment error e_c (followers)."""
    surface_error: np.ndarray
    """(k, 4) the error inside sigma (e, or the expanded e_ac)."""
    sigma: np.ndarray
    """(k, 4) sliding variable."""
    u: np.ndarray
    """(k, 4) auxiliary input of the law."""
    gains: np.ndarray
    """(k, 4) adaptive gains after this step's update."""
    saturated: np.ndarray
    """(k, 4) bool: axis hit a limit (its gain was frozen)."""


class FormationContainmentController:
    """Computes commands for ``agents`` (config indices) from the whole fleet's state."""

    def __init__(
        self,
        graph: InteractionGraph,
        mission: Mission,
        section: ControllerSection,
        agents: Sequence[int] | None = None,
        kind: ControllerKind | None = None,
    ) -> None:
        self.graph = graph
        self.mission = mission
        self.section = section
        n_all = len(graph.ids)
        self.agents = np.arange(n_all) if agents is None else np.asarray(agents, dtype=int)
        if len(np.unique(self.agents)) != len(self.agents):
            raise ValueError("agents must be distinct vehicle indices")
        self.lam = np.asarray(section.sliding_lambda, dtype=float)
        self.law: SlidingLaw = make_law(section, len(self.agents), kind)
        self.limiter = CommandLimiter(section.limits, len(self.agents))

        leaders = graph.leader_index
        followers = graph.follower_index
        leader_pos = {int(v): k for k, v in enumerate(leaders)}
        follower_pos = {int(v): k for k, v in enumerate(followers)}
        is_leader = graph.is_leader[self.agents]
        # Rows of this controller's arrays, and where they sit in the leader / follower blocks.
        self._leader_rows = np.flatnonzero(is_leader)
        self._leader_slot = np.array(
            [leader_pos[int(a)] for a in self.agents[is_leader]], dtype=int
        )
        self._follower_rows = np.flatnonzero(~is_leader)
        self._follower_slot = np.array(
            [follower_pos[int(a)] for a in self.agents[~is_leader]], dtype=int
        )
        self._leaders = leaders
        self._followers = followers
        self._w = graph.containment_weights
        self._follower_row = {int(j): r for r, j in enumerate(followers)}
        self._yaw_reference = np.argmax(self._w, axis=1) if self._w.size else np.zeros(0, int)
        self._l_n = graph.l_n
        ff = graph.adjacency[np.ix_(followers, followers)]
        self._a_ff = ff[self._follower_slot]
        expand = np.eye(len(followers)) + self._l_n  # I + L_N
        self._surface_map = (expand if section.collision_avoidance else np.eye(len(followers)))[
            self._follower_slot
        ]
        self._leader_agents = leaders[self._leader_slot]
        self._scale = (1.0 + graph.degrees[followers])[self._follower_slot][:, None]
        self._avoid = section.collision_avoidance
        self._use_broadcast = section.neighbour_feedforward is NeighbourFeedforward.BROADCAST

    @property
    def gains(self) -> np.ndarray:
        return self.law.gains

    # -- the containment targets of every follower -------------------------------------------

    def containment(self, xi: np.ndarray, xi_dot: np.ndarray):
        """xi_dc, e_c and e_c' for every follower (n, 4), from every vehicle's xi and xi'.

        Headings are averaged about the follower's most-weighted leader,
        psi_dc,i = psi_r + sum_j W_ij wrap(psi_j - psi_r) (rows of W sum to 1), so leaders on
        either side of +-pi average to pi rather than 0, whatever the follower's own heading.
        """
        lead, fol, w = self._leaders, self._followers, self._w
        desired = w @ xi[lead]
        yaw_lead = xi[lead, 3]
        yaw_ref = yaw_lead[self._yaw_reference]
        spread = wrap(yaw_lead[None, :] - yaw_ref[:, None])
        desired[:, 3] = wrap(yaw_ref + (w * spread).sum(axis=1))
        e = desired - xi[fol]
        e[:, 3] = wrap(e[:, 3])
        e_dot = w @ xi_dot[lead] - xi_dot[fol]
        return desired, e, e_dot

    def at_containment_points(self, state: FleetState, vehicles) -> FleetState:
        """A copy of ``state`` with the followers ``vehicles`` (config indices) moved to their
        containment points, moving as those points move.

        Their containment errors are then zero, so the expanded error's coupling to them
        vanishes and the others' laws fly on the leaders alone: what a follower's neighbours do
        once it is lost for good (docs/mesh.md). A containment point depends on the leaders
        only, so nothing else changes.
        """
        out = state.copy()
        rows = [self._follower_row[v] for v in vehicles if v in self._follower_row]
        if not rows:
            return out
        n = len(state.yaw)
        xi, xi_dot = np.empty((n, 4)), np.empty((n, 4))
        xi[:, :3], xi[:, 3] = state.position, state.yaw
        xi_dot[:, :3], xi_dot[:, 3] = state.velocity, state.yaw_rate
        desired, _, _ = self.containment(xi, xi_dot)
        desired_dot = self._w @ xi_dot[self._leaders]
        desired_acc = self._w @ state.acceleration[self._leaders]
        for r in rows:
            j = self._followers[r]
            out.position[j], out.yaw[j] = desired[r, :3], desired[r, 3]
            out.velocity[j], out.yaw_rate[j] = desired_dot[r, :3], desired_dot[r, 3]
            out.acceleration[j] = desired_acc[r]
        return out

    # -- one control step --------------------------------------------------------------------

    def step(self, t: float, state: FleetState, dt: float) -> ControlOutput:
        n = len(state.yaw)
        xi = np.empty((n, 4))
        xi[:, :3] = state.position
        xi[:, 3] = state.yaw
        xi_dot = np.empty((n, 4))
        xi_dot[:, :3] = state.velocity
        xi_dot[:, 3] = state.yaw_rate
        desired, error, surface, surface_dot, feedforward = np.zeros((5, len(self.agents), 4))

        lr = self._leader_rows
        if len(lr):
            ref = self.mission.leader_references(t)
            slot, who = self._leader_slot, self._leader_agents
            e = ref.position[slot] - xi[who]
            e[:, 3] = wrap(e[:, 3])
            desired[lr] = ref.position[slot]
            error[lr] = e
            surface[lr] = e
            surface_dot[lr] = ref.velocity[slot] - xi_dot[who]
            feedforward[lr] = ref.acceleration[slot]

        fr = self._follower_rows
        if len(fr):
            xi_dc, e_c, e_c_dot = self.containment(xi, xi_dot)
            slot = self._follower_slot
            desired[fr] = xi_dc[slot]
            error[fr] = e_c[slot]
            surface[fr] = self._surface_map @ e_c  # (I + L_N) rows, or identity rows
            surface_dot[fr] = self._surface_map @ e_c_dot
            if self._use_broadcast:
                acc_dc = self._w @ state.acceleration[self._leaders]  # xi''_dc of every follower
                feedforward[fr] = acc_dc[slot]

        lam = self.lam
        sigma = surface_dot + lam * surface
        u = self.law.output(sigma)
        command = feedforward + lam * surface_dot - u
        if len(fr) and self._avoid:
            correction = lam * surface_dot[fr] - u[fr]
            if self._use_broadcast:
                correction -= self._a_ff @ (acc_dc - state.acceleration[self._followers])
            command[fr] = feedforward[fr] + correction / self._scale

        command, yaw_rate, saturated = self.limiter.apply(command, state.yaw_rate[self.agents], dt)
        self.law.update(sigma, dt, saturated)
        return ControlOutput(
            acceleration=command[:, :3],
            yaw_rate=yaw_rate,
            command=command,
            desired=desired,
            error=error,
            surface_error=surface,
            sigma=sigma,
            u=u,
            gains=self.law.gains.copy(),
            saturated=saturated,
        )

    def hold_step(self, state: FleetState, target: np.ndarray, dt: float) -> ControlOutput:
        """Fly the controlled agents to fixed ``target`` states (k, 4) with the same law.

        The degraded mode of a follower that lost a dependency: it tracks its last safe desired
        state like a leader tracks a stopped reference, with the gains it already adapted.
        """
        agents = self.agents
        xi = np.empty((len(agents), 4))
        xi[:, :3] = state.position[agents]
        xi[:, 3] = state.yaw[agents]
        target = np.asarray(target, dtype=float).reshape(len(agents), 4)
        error = target - xi
        error[:, 3] = wrap(error[:, 3])
        error_dot = np.empty((len(agents), 4))
        error_dot[:, :3] = -state.velocity[agents]
        error_dot[:, 3] = -state.yaw_rate[agents]
        sigma = error_dot + self.lam * error
        u = self.law.output(sigma)
        command = self.lam * error_dot - u
        command, yaw_rate, saturated = self.limiter.apply(command, state.yaw_rate[agents], dt)
        self.law.update(sigma, dt, saturated)
        return ControlOutput(
            acceleration=command[:, :3],
            yaw_rate=yaw_rate,
            command=command,
            desired=target.copy(),
            error=error,
            surface_error=error,
            sigma=sigma,
            u=u,
            gains=self.law.gains.copy(),
            saturated=saturated,
        )
