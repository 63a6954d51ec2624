"""The degradation policy: who depends on whom, hold, land after every leader is gone, resume."""

from __future__ import annotations

import numpy as np

from companion.config import build_graph, load_fleet_config, parse_fleet_config
from companion.mesh.degradation import (
    DegradationAction,
    DegradationPolicy,
    control_dependencies,
)
from tests.conftest import PAPER, minimal_fleet

HOLD, LAND, NOMINAL = DegradationAction.HOLD, DegradationAction.LAND, DegradationAction.NOMINAL


def _mini_policy(**kw) -> DegradationPolicy:
    graph = build_graph(parse_fleet_config(minimal_fleet()))  # L1, L2, F1 (hears both)
    return DegradationPolicy(graph, 2, **kw)


def test_dependencies_follow_the_graph_and_the_containment_weights() -> None:
    config = load_fleet_config(PAPER)
    graph = build_graph(config)
    ids = graph.ids
    for v in config.vehicles:
        deps = {ids[d] for d in control_dependencies(graph, v.index)}
        if v.role.value == "leader":
            assert deps == set()
            continue
        assert set(v.neighbours) <= deps
        f_row = list(graph.follower_index).index(v.index)
        weighted = {ids[graph.leader_index[k]] for k in np.flatnonzero(
            graph.containment_weights[f_row] > 1e-12)}  # fmt: skip
        assert weighted <= deps
        assert v.id not in deps


def test_a_leader_never_degrades() -> None:
    graph = build_graph(parse_fleet_config(minimal_fleet()))
    policy = DegradationPolicy(graph, 0)
    d = policy.update(1.0, [True, False, False])
    assert d.action is NOMINAL and d.unusable == ()


def test_losing_one_leader_holds_the_last_safe_desired_state_then_resumes() -> None:
    p = _mini_policy(resume_after_s=0.5)
    ok = [True, True, True]
    assert p.update(0.0, ok, desired=[1.0, 2.0, 3.0, 0.5]).action is NOMINAL
    assert p.update(0.1, ok, desired=[1.1, 2.0, 3.0, 0.5]).action is NOMINAL
    d = p.update(0.2, [False, True, True], desired=[9.0, 9.0, 9.0, 9.0])
    assert d.action is HOLD and d.unusable == ("L1",) and d.since == 0.2
    assert d.hold_target == (1.1, 2.0, 3.0, 0.5)  # not this step's (unsafe) desired state
    assert "L1" in d.reason
    # Back, but not for long enough: still holding; a relapse restarts the dwell.
    assert p.update(0.3, ok, desired=[5, 5, 5, 5]).action is HOLD
    assert p.update(0.5, [False, True, True]).action is HOLD
    assert p.update(0.6, ok).action is HOLD
    assert p.update(1.0, ok).action is HOLD
    d = p.update(1.1, ok, desired=[1.2, 2.0, 3.0, 0.5])
    assert d.action is NOMINAL and d.hold_target is None and d.since is None


def test_losing_every_leader_holds_then_lands_and_stays_landed() -> None:
    p = _mini_policy(hold_before_land_s=2.0)
    p.update(0.0, [True, True, True], desired=[0.0, 0.0, 1.0, 0.0])
    d = p.update(1.0, [False, False, True])
    assert d.action is HOLD and d.hold_target == (0.0, 0.0, 1.0, 0.0)
    assert p.update(2.9, [False, False, True]).action is HOLD
    d = p.update(3.0, [False, False, True])
    assert d.action is LAND and d.since == 3.0 and "every leader" in d.reason
    assert p.update(10.0, [True, True, True]).action is LAND  # final until an operator acts
    p.reset()
    assert p.update(11.0, [True, True, True]).action is NOMINAL


def test_land_timer_starts_when_the_last_leader_goes() -> None:
    p = _mini_policy(hold_before_land_s=1.0)
    p.update(0.0, [True, True, True], desired=[0, 0, 1, 0])
    assert p.update(0.0, [False, True, True]).action is HOLD
    assert p.update(5.0, [False, True, True]).action is HOLD  # one leader left: no landing
    assert p.update(5.5, [False, False, True]).action is HOLD
    assert p.update(6.4, [False, False, True]).action is HOLD
    assert p.update(6.5, [False, False, True]).action is LAND


def test_degraded_from_the_start_holds_its_own_position() -> None:
    p = _mini_policy()
    d = p.update(0.0, [True, False, True], own=[4.0, 5.0, 0.0, 1.0])
    assert d.action is HOLD and d.hold_target == (4.0, 5.0, 0.0, 1.0)


def test_a_lost_follower_neighbour_decouples_instead_of_holding() -> None:
    """In the paper's graph some followers listen to followers: a dead one must not freeze them."""
    config = load_fleet_config(PAPER)
    graph = build_graph(config)
    ids = list(graph.ids)
    listener = next(v for v in config.vehicles if any(n.startswith("F") for n in v.neighbours))
    lost = next(n for n in listener.neighbours if n.startswith("F"))
    policy = DegradationPolicy(graph, listener.index)
    usable = np.ones(len(ids), dtype=bool)
    assert policy.update(0.0, usable, desired=[0.0, 0.0, 1.0, 0.0]).decoupled == ()
    usable[ids.index(lost)] = False
    d = policy.update(0.1, usable, desired=[0.1, 0.0, 1.0, 0.0])
    assert d.action is NOMINAL and d.decoupled == (ids.index(lost),)
    assert lost in d.unusable and lost in d.reason
    leader = next(n for n in listener.neighbours if n.startswith("L"))
    usable[ids.index(leader)] = False  # a leader as well: that one still holds
    d = policy.update(0.2, usable)
    assert d.action is HOLD and leader in d.unusable


def test_a_decoupled_neighbour_sits_at_its_containment_point() -> None:
    from companion.config import build_mission
    from companion.control.formation_containment import (
        FleetState,
        FormationContainmentController,
    )

    config = load_fleet_config(PAPER)
    graph = build_graph(config)
    law = FormationContainmentController(graph, build_mission(config), config.controller)
    rng = np.random.default_rng(3)
    n = len(graph.ids)
    state = FleetState(
        rng.normal(0, 1, (n, 3)),
        rng.normal(0, 0.3, (n, 3)),
        rng.normal(0, 1, n),
        rng.normal(0, 0.1, n),
        rng.normal(0, 1, (n, 4)),
    )
    j = int(graph.follower_index[1])
    before = state.position.copy()
    moved = law.at_containment_points(state, [j])
    xi = np.column_stack([moved.position, moved.yaw])
    xi_dot = np.column_stack([moved.velocity, moved.yaw_rate])
    _, e, e_dot = law.containment(xi, xi_dot)
    assert np.allclose(e[1], 0.0) and np.allclose(e_dot[1], 0.0)
    others = [k for k in range(n) if k != j]
    assert np.array_equal(moved.position[others], state.position[others])  # nobody else moved
    assert np.array_equal(state.position, before)  # and the input was not touched
    leaders = graph.leader_index
    w_row = graph.containment_weights[1]
    assert np.allclose(moved.acceleration[j], w_row @ state.acceleration[leaders])


def test_leaders_not_heard_yet_at_the_start_end_the_hold_on_their_first_state() -> None:
    """Real time: a follower's first tick can come before its leaders' first state of mission
    time. That hold ends on the tick both are heard, without the flapping link's dwell; a leader
    lost after it was heard still waits the dwell."""
    p = _mini_policy(resume_after_s=0.5)
    d = p.update(0.0, [False, False, True], own=[-2.0, 0.0, 0.0, 0.0])
    assert d.action is HOLD and "first state" in d.reason
    assert d.hold_target == (-2.0, 0.0, 0.0, 0.0)  # on the ground where it stands
    assert p.update(0.01, [True, False, True]).action is HOLD  # L2 not heard yet
    assert p.update(0.02, [True, True, True], desired=[0, 0, 0.1, 0]).action is NOMINAL
    # Heard once and lost: the ordinary hold with its dwell.
    d = p.update(0.03, [False, True, True])
    assert d.action is HOLD and "lost L1" in d.reason
    assert p.update(0.04, [True, True, True]).action is HOLD
    assert p.update(0.55, [True, True, True]).action is NOMINAL


def test_a_leader_lost_while_another_was_never_heard_keeps_the_dwell() -> None:
    p = _mini_policy(resume_after_s=0.5)
    assert p.update(0.0, [True, False, True], own=[0, 0, 0, 0]).action is HOLD  # L2 late
    assert p.update(0.01, [False, False, True]).action is HOLD  # and L1, heard, is lost
    assert p.update(0.02, [True, True, True]).action is HOLD
    assert p.update(0.6, [True, True, True]).action is NOMINAL
