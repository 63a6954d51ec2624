"""What a vehicle does when the mesh stops delivering a vehicle its control law depends on.

Pure logic (no clock, no I/O): the control loop calls :meth:`DegradationPolicy.update` every
step with the mission time and which vehicles' mesh states are usable, and acts on the
returned decision. The policy, in full:

- **Dependencies.** A leader's law uses only the mission (the virtual leader every vehicle
  computes itself), so a leader depends on nobody and always flies NOMINAL. A follower's command
  uses its graph neighbours and, through its containment point, every leader with a non-zero
  containment weight for it or for one of its follower neighbours
  (:func:`control_dependencies`).
- **A follower neighbour lost → decoupled, still NOMINAL.** A follower's containment point
  depends on the leaders only; its follower neighbours enter through the expanded error's
  coupling and their feed-forward. When one of them is unusable, the law flies on with that
  neighbour assumed at its own containment point (zero error, no coupling:
  :meth:`FormationContainmentController.at_containment_points`), so a dead follower cannot
  freeze the ones that listened to it; keeping clear of it is the safety filter's job.
- **NOMINAL → HOLD.** As soon as a *leader* it depends on is unusable (lost, or never heard),
  the follower holds its *last safe desired state*: the desired state ``xi_dc`` of the last
  step at which all its leaders were usable (its own position if there never was one).
  Holding, not extrapolating: a stale leader's state must not steer it.
- **HOLD → LAND.** If every leader it depends on is unusable, it keeps holding for
  ``hold_before_land_s`` (the leaders may come back) and then lands where it is. LAND is
  final: it is not undone when the leaders return; an operator ``start`` (:meth:`reset`) is
  needed.
- **HOLD → NOMINAL.** When every leader it depends on has been usable again for
  ``resume_after_s`` continuously, it resumes the control law (hysteresis against a flapping
  link). A hold only for leaders *never heard yet* (the mission's first ticks in real time,
  before their first state of mission time has arrived) ends as soon as they are heard: a first
  packet is not a flapping link, and a 0.5 s wait there cost every real-time take-off one or two
  followers' first half second.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion.config import FleetConfig, build_graph
from companion.control.graph import InteractionGraph
from companion.mesh.settings import MeshSettings

_WEIGHT_EPS = 1e-12


class DegradationAction(StrEnum):
    NOMINAL = "nominal"
    """Fly the control law."""
    HOLD = "hold"
    """Hold ``hold_target`` (position and yaw, zero velocity)."""
    LAND = "land"
    """Land in place; final until :meth:`DegradationPolicy.reset`."""


@dataclass(frozen=True)
class DegradationDecision:
    """The policy's verdict for one control step."""

    action: DegradationAction
    """What to fly."""
    reason: str
    """One line for logs and telemetry ("" when nominal)."""
    unusable: tuple[str, ...]
    """Ids of the dependencies that are unusable now."""
    hold_target: tuple[float, float, float, float] | None
    """[x, y, z, yaw] to hold when not NOMINAL (last safe desired state); None if unknown."""
    since: float | None
    """Mission time the current HOLD/LAND began (None when NOMINAL)."""
    decoupled: tuple[int, ...] = ()
    """Config indices of unusable follower dependencies, assumed at their containment points."""

    @property
    def degraded(self) -> bool:
        return self.action is not DegradationAction.NOMINAL


def control_dependencies(graph: InteractionGraph, index: int) -> frozenset[int]:
    """Indices of the vehicles whose state enters vehicle ``index``'s command."""
    if graph.is_leader[index]:
        return frozenset()
    followers = graph.follower_index.tolist()
    leaders = graph.leader_index
    w = graph.containment_weights
    neighbours = set(np.flatnonzero(graph.adjacency[index]).tolist())
    out = set(neighbours)
    for f in {index} | (neighbours - set(leaders.tolist())):
        row = w[followers.index(f)]
        out.update(leaders[row > _WEIGHT_EPS].tolist())
    out.discard(index)
    return frozenset(out)


class DegradationPolicy:
    """The state machine above for one vehicle."""

    def __init__(
        self,
        graph: InteractionGraph,
        index: int,
        *,
        hold_before_land_s: float = 5.0,
        resume_after_s: float = 0.5,
    ) -> None:
        self.ids = graph.ids
        self.index = index
        self.dependencies = tuple(sorted(control_dependencies(graph, index)))
        self.leader_dependencies = tuple(d for d in self.dependencies if graph.is_leader[d])
        self.follower_dependencies = tuple(d for d in self.dependencies if not graph.is_leader[d])
        self.hold_before_land_s = hold_before_land_s
        self.resume_after_s = resume_after_s
        self.reset()

    @classmethod
    def for_vehicle(
        cls, config: FleetConfig, vehicle_id: str, settings: MeshSettings
    ) -> DegradationPolicy:
        return cls(
            build_graph(config),
            config.vehicle(vehicle_id).index,
            hold_before_land_s=settings.hold_before_land_s,
            resume_after_s=settings.resume_after_s,
        )

    def reset(self) -> None:
        """Back to NOMINAL (after an operator restart); forgets the hold target."""
        self._action = DegradationAction.NOMINAL
        self._since: float | None = None
        self._all_leaders_since: float | None = None
        self._usable_since: float | None = None
        self._safe: tuple[float, float, float, float] | None = None
        self._reason = ""
        self._decoupled: tuple[int, ...] = ()
        self._heard: set[int] = set()  # dependencies usable at least once since the reset
        self._first_wait = False  # holding only for dependencies never heard yet

    def update(
        self,
        t: float,
        usable: np.ndarray | Sequence[bool],
        desired: Sequence[float] | None = None,
        own: Sequence[float] | None = None,
    ) -> DegradationDecision:
        """One step: ``usable`` (N,) is the mesh snapshot's ``fresh`` mask.

        ``desired`` is this step's desired state [x, y, z, yaw] from the control law (recorded as
        the safe one while NOMINAL); ``own`` the vehicle's own [x, y, z, yaw], the hold target
        when no safe desired state was ever recorded.
        """
        self._decoupled = tuple(d for d in self.follower_dependencies if not usable[d])
        unusable = [d for d in self.leader_dependencies if not usable[d]]
        bad = tuple(self.ids[d] for d in unusable)
        all_leaders = bool(self.leader_dependencies) and all(
            not usable[d] for d in self.leader_dependencies
        )
        if bad and self._safe is None and own is not None:
            self._safe = _xi(own)
        late_only = self._note_heard(unusable, usable)
        if self._action is DegradationAction.NOMINAL:
            if not bad:
                if desired is not None:
                    self._safe = _xi(desired)
                return self._decision(bad)
            self._enter(DegradationAction.HOLD, t, f"holding: lost {', '.join(bad)}")
            self._first_wait = late_only
        if self._action is DegradationAction.LAND:
            return self._decision(bad)
        # HOLD
        if all_leaders:
            if self._all_leaders_since is None:
                self._all_leaders_since = t
            if t - self._all_leaders_since >= self.hold_before_land_s:
                self._enter(
                    DegradationAction.LAND,
                    t,
                    f"landing: every leader lost for {t - self._all_leaders_since:.3g} s",
                )
                return self._decision(bad)
        else:
            self._all_leaders_since = None
        if bad:
            self._usable_since = None
            what = "waiting for the first state of" if self._first_wait else "lost"
            self._reason = f"holding: {what} {', '.join(bad)}"
        else:
            if self._usable_since is None:
                self._usable_since = t
            if self._first_wait or t - self._usable_since >= self.resume_after_s:
                self._first_wait = False
                self._action, self._since, self._reason = DegradationAction.NOMINAL, None, ""
                self._usable_since = None
                if desired is not None:
                    self._safe = _xi(desired)
                return self._decision(bad)
            self._reason = "holding: dependencies back, resuming soon"
        return self._decision(bad)

    def _note_heard(self, unusable: list[int], usable) -> bool:
        """Remember who was ever usable; True when none of ``unusable`` ever was (late, not
        lost). A leader heard before and unusable now ends a first-state wait."""
        late_only = not self._heard.intersection(unusable)
        if not late_only:
            self._first_wait = False
        self._heard.update(d for d in self.dependencies if usable[d])
        return late_only

    def _enter(self, action: DegradationAction, t: float, reason: str) -> None:
        self._action, self._since, self._reason = action, t, reason
        self._usable_since = None

    def _decision(self, bad: tuple[str, ...]) -> DegradationDecision:
        nominal = self._action is DegradationAction.NOMINAL
        lost_followers = tuple(self.ids[d] for d in self._decoupled)
        reason = self._reason
        if nominal and lost_followers:
            reason = f"decoupled from {', '.join(lost_followers)}"
        return DegradationDecision(
            self._action,
            reason,
            bad + lost_followers,
            None if nominal else self._safe,
            self._since,
            self._decoupled,
        )


def _xi(values: Sequence[float]) -> tuple[float, float, float, float]:
    x, y, z, yaw = (float(v) for v in values[:4])
    return (x, y, z, yaw)
