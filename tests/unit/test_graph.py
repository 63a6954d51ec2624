"""Interaction graph: containment weights and Assumption 1 on random digraphs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import ConfigError
from companion.control.graph import InteractionGraph


@st.composite
def leader_reachable_digraphs(draw):
    """Random graphs where each follower hears at least one earlier-built reachable agent."""
    m = draw(st.integers(1, 5))
    n = draw(st.integers(1, 7))
    leaders = [f"L{k}" for k in range(m)]
    followers = [f"F{k}" for k in range(n)]
    neighbours = {lid: () for lid in leaders}
    reachable = list(leaders)
    for fid in followers:
        first = draw(st.sampled_from(reachable))
        extra = draw(st.lists(st.sampled_from(leaders + followers), max_size=4, unique=True))
        heard = [first] + [x for x in extra if x not in (first, fid)]
        neighbours[fid] = tuple(heard)
        reachable.append(fid)
    ids = draw(st.permutations(leaders + followers))  # config order is arbitrary
    return InteractionGraph.from_neighbours(ids, leaders, neighbours)


@settings(max_examples=200, deadline=None)
@given(leader_reachable_digraphs())
def test_containment_weights_are_row_stochastic_and_non_negative(graph):
    w = graph.containment_weights
    assert w.shape == (len(graph.follower_index), len(graph.leader_index))
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    assert (w >= -1e-12).all()
    assert abs(np.linalg.det(graph.l_n)) > 1e-12  # Assumption 1 <=> L_N non-singular


@settings(max_examples=100, deadline=None)
@given(leader_reachable_digraphs())
def test_laplacian_rows_sum_to_zero_and_partition(graph):
    lap = graph.laplacian
    np.testing.assert_allclose(lap.sum(axis=1), 0.0)
    # Followers' target: L_N W + L_M = 0 (what lets e_ac reduce to (I + L_N) e_c).
    np.testing.assert_allclose(graph.l_n @ graph.containment_weights + graph.l_m, 0.0, atol=1e-9)
    assert (lap[graph.leader_index] == 0).all()


def test_unreachable_followers_are_all_named():
    with pytest.raises(ConfigError) as err:
        InteractionGraph.from_neighbours(
            ["L1", "F1", "F2", "F3"],
            ["L1"],
            {"L1": (), "F1": ("L1",), "F2": ("F3",), "F3": ("F2",)},
        )
    assert "F2" in str(err.value) and "F3" in str(err.value) and "F1" not in str(err.value)


def test_directed_path_through_followers_is_enough():
    g = InteractionGraph.from_neighbours(
        ["L1", "F1", "F2"], ["L1"], {"L1": (), "F1": ("L1",), "F2": ("F1",)}
    )
    np.testing.assert_allclose(g.containment_weights, [[1.0], [1.0]])
    # Not symmetric: the code must not assume the paper's "Hermitian" L_N.
    assert not np.allclose(g.l_n, g.l_n.T)


@pytest.mark.parametrize(
    ("neighbours", "message"),
    [
        ({"L1": ("F1",), "F1": ("L1",)}, "leaders take no neighbours"),
        ({"L1": (), "F1": ("L9",)}, "unknown neighbour 'L9'"),
        ({"L1": (), "F1": ("F1", "L1")}, "lists itself"),
        ({"L1": (), "F1": ("L1", "L1")}, "listed twice"),
    ],
)
def test_bad_graphs_are_refused(neighbours, message):
    with pytest.raises(ConfigError, match=message):
        InteractionGraph.from_neighbours(["L1", "F1"], ["L1"], neighbours)


def test_a_fleet_without_leaders_is_refused():
    with pytest.raises(ConfigError, match="no leader"):
        InteractionGraph.from_neighbours(["F1"], [], {"F1": ()})
