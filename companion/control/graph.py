"""The interaction graph: who listens to whom, and the containment weights it implies.

Conventions follow the control-math note: ``a_ij = 1`` when agent i *receives* state from agent
j; leaders receive from nobody (only the virtual leader). Vehicles keep their config order here;
``follower_index`` / ``leader_index`` pick the Laplacian's partition out of it, so the paper's
"followers first" ordering is a view, not a renumbering that ports and logs would have to follow.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError


@dataclass(frozen=True, eq=False)
class InteractionGraph:
    ids: tuple[str, ...]
    """Vehicle ids in config order."""
    is_leader: np.ndarray
    """(N,) bool."""
    adjacency: np.ndarray
    """(N, N) 0/1, row i = the agents i receives from."""

    @classmethod
    def from_neighbours(
        cls, ids: Sequence[str], leaders: Sequence[str], neighbours: dict[str, Sequence[str]]
    ) -> InteractionGraph:
        """Build and check the graph; raises :class:`ConfigError` naming what is wrong."""
        ids = tuple(ids)
        index = {vid: k for k, vid in enumerate(ids)}
        if len(index) != len(ids):
            dup = next(v for v in ids if ids.count(v) > 1)
            raise ConfigError(f"vehicle id {dup!r} appears more than once")
        leader_set = set(leaders)
        adjacency = np.zeros((len(ids), len(ids)))
        for vid, heard in neighbours.items():
            i = index[vid]
            if vid in leader_set and heard:
                raise ConfigError(
                    f"vehicle {vid}: leaders take no neighbours (they follow the virtual leader), "
                    f"got {', '.join(heard)}"
                )
            for other in heard:
                if other not in index:
                    raise ConfigError(f"vehicle {vid}: unknown neighbour {other!r}")
                if other == vid:
                    raise ConfigError(f"vehicle {vid}: lists itself as a neighbour")
                if adjacency[i, index[other]]:
                    raise ConfigError(f"vehicle {vid}: neighbour {other!r} listed twice")
                adjacency[i, index[other]] = 1.0
        is_leader = np.array([vid in leader_set for vid in ids])
        graph = cls(ids, is_leader, adjacency)
        graph.check_leader_reachability()
        return graph

    # -- partition ------------------------------------------------------------------------

    @property
    def follower_index(self) -> np.ndarray:
        return np.flatnonzero(~self.is_leader)

    @property
    def leader_index(self) -> np.ndarray:
        return np.flatnonzero(self.is_leader)

    @property
    def degrees(self) -> np.ndarray:
        """In-degree d_i (row sums of A), leaders included."""
        return self.adjacency.sum(axis=1)

    @property
    def laplacian(self) -> np.ndarray:
        return np.diag(self.degrees) - self.adjacency

    @property
    def l_n(self) -> np.ndarray:
        """Follower-to-follower block (n, n)."""
        f = self.follower_index
        return self.laplacian[np.ix_(f, f)]

    @property
    def l_m(self) -> np.ndarray:
        """Leader-to-follower block (n, m)."""
        return self.laplacian[np.ix_(self.follower_index, self.leader_index)]

    # -- assumption 1 and the containment weights -------------------------------------------

    def unreachable_followers(self) -> list[str]:
        """Followers with no directed path from any leader (Assumption 1 fails for them)."""
        reached = set(self.leader_index.tolist())
        queue = deque(reached)
        listeners = self.adjacency.T  # listeners[j, i] = 1 when i receives from j
        while queue:
            j = queue.popleft()
            for i in np.flatnonzero(listeners[j]):
                if i not in reached:
                    reached.add(int(i))
                    queue.append(int(i))
        return [self.ids[i] for i in self.follower_index if i not in reached]

    def check_leader_reachability(self) -> None:
        if not self.is_leader.any():
            raise ConfigError("the fleet has no leader: containment needs at least one")
        lost = self.unreachable_followers()
        if lost:
            raise ConfigError(
                "no leader reaches follower"
                + ("s " if len(lost) > 1 else " ")
                + ", ".join(lost)
                + " (Assumption 1: give each a directed path from a leader through 'neighbours')"
            )

    @property
    def containment_weights(self) -> np.ndarray:
        """W = -L_N^{-1} L_M (n, m): row i holds the convex weights of follower i's target."""
        if len(self.follower_index) == 0:
            return np.zeros((0, len(self.leader_index)))
        return -np.linalg.solve(self.l_n, self.l_m)

    def describe(self) -> str:
        """Human-readable adjacency, for ``fleet check``."""
        width = max(len(v) for v in self.ids)
        head = " " * (width + 2) + " ".join(f"{v:>{width}}" for v in self.ids)
        rows = [head]
        for i, vid in enumerate(self.ids):
            cells = " ".join(f"{int(a):>{width}}" for a in self.adjacency[i])
            rows.append(f"{vid:>{width}}  {cells}")
        return "\n".join(rows)
