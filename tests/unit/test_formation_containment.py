"""The fleet law: expanded error, per-vehicle == whole-fleet, convergence, limits, bad inputs."""

import dataclasses

import numpy as np
import pytest

from companion.config import build_graph, build_mission, load_fleet_config, parse_fleet_config
from companion.control.formation_containment import FleetState, FormationContainmentController
from sitl_bridge.fleet.metrics import hull_distance
from tests.conftest import PAPER, minimal_fleet


def _state(cfg, rng=None):
    n = len(cfg.vehicles)
    s = FleetState.zeros(n)
    s.position[:] = [v.initial[:3] for v in cfg.vehicles]
    s.yaw[:] = [v.initial[3] for v in cfg.vehicles]
    if rng is not None:
        s.position += rng.normal(0, 0.5, (n, 3))
        s.velocity[:] = rng.normal(0, 0.5, (n, 3))
        s.yaw[:] = rng.uniform(-np.pi, np.pi, n)
        s.yaw_rate[:] = rng.normal(0, 0.3, n)
        s.acceleration[:] = rng.normal(0, 1.0, (n, 4))
    return s


@pytest.fixture(scope="module")
def paper():
    return load_fleet_config(PAPER)


def test_expanded_error_is_i_plus_l_n_times_containment_error(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    ctl = FormationContainmentController(graph, mission, paper.controller)
    state = _state(paper, np.random.default_rng(1))
    out = ctl.step(0.0, state, 0.01)
    f = graph.follower_index
    e_c = out.error[f]
    expected = (np.eye(len(f)) + graph.l_n) @ e_c
    np.testing.assert_allclose(out.surface_error[f, :3], expected[:, :3], atol=1e-12)
    # Per follower: (1 + d_i) e_c,i - sum_j a_ij e_c,j
    i = 0
    a = graph.adjacency[np.ix_(f, f)]
    manual = (1 + graph.degrees[f[i]]) * e_c[i] - a[i] @ e_c
    np.testing.assert_allclose(out.surface_error[f[i], :3], manual[:3], atol=1e-12)


def test_avoidance_off_uses_the_plain_containment_error(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    sec = dataclasses.replace(paper.controller, collision_avoidance=False)
    ctl = FormationContainmentController(graph, mission, sec)
    out = ctl.step(0.0, _state(paper, np.random.default_rng(2)), 0.01)
    np.testing.assert_allclose(out.surface_error, out.error)


@pytest.mark.parametrize("avoid", [True, False])
@pytest.mark.parametrize("ff", ["broadcast", "ignore"])
def test_one_vehicle_controller_equals_its_row_of_the_fleet_controller(paper, avoid, ff):
    """What a companion computes for itself is what the simulator computes for it."""
    from companion.config import NeighbourFeedforward

    sec = dataclasses.replace(
        paper.controller, collision_avoidance=avoid, neighbour_feedforward=NeighbourFeedforward(ff)
    )
    graph, mission = build_graph(paper), build_mission(paper)
    fleet = FormationContainmentController(graph, mission, sec)
    singles = [
        FormationContainmentController(graph, mission, sec, agents=[k])
        for k in range(len(paper.vehicles))
    ]
    rng = np.random.default_rng(3)
    for step in range(50):
        state = _state(paper, rng)
        t = 0.01 * step
        whole = fleet.step(t, state, 0.01)
        for k, single in enumerate(singles):
            own = single.step(t, state, 0.01)
            np.testing.assert_allclose(own.command[0], whole.command[k], atol=1e-12)
            np.testing.assert_allclose(own.gains[0], whole.gains[k], atol=1e-12)
            np.testing.assert_allclose(own.yaw_rate[0], whole.yaw_rate[k], atol=1e-12)


def _fly_double_integrator(cfg, seconds, dt=0.01):
    graph, mission = build_graph(cfg), build_mission(cfg)
    ctl = FormationContainmentController(graph, mission, cfg.controller)
    s = _state(cfg)
    for k in range(int(seconds / dt)):
        out = ctl.step(k * dt, s, dt)
        s.acceleration[:] = out.command
        s.velocity += dt * out.acceleration
        s.position += dt * s.velocity
        s.yaw_rate[:] = out.yaw_rate
        s.yaw += dt * out.yaw_rate
        s.position[:, 2] = np.maximum(s.position[:, 2], 0.0)
    return graph, s, out


def test_followers_converge_to_their_containment_points_inside_the_hull(paper):
    graph, s, _out = _fly_double_integrator(paper, 12.0)
    lead, fol = graph.leader_index, graph.follower_index
    target = graph.containment_weights @ s.position[lead]
    np.testing.assert_allclose(s.position[fol], target, atol=0.02)
    assert (hull_distance(s.position[fol], s.position[lead]) < 0.02).all()
    # Leaders hold the square at the virtual leader's takeoff altitude.
    ref = build_mission(paper).leader_references(12.0).position
    np.testing.assert_allclose(s.position[lead], ref[:, :3], atol=0.02)
    # Followers turn to the leaders' heading (pi), through the wrap.
    assert (np.cos(s.yaw[fol]) < -0.999).all()


def test_yaw_containment_is_wrap_safe():
    data = minimal_fleet()
    data["vehicles"][0]["initial"] = [1.0, 0.0, 0.0, np.pi - 0.1]
    data["vehicles"][1]["initial"] = [-1.0, 0.0, 0.0, -np.pi + 0.1]
    cfg = parse_fleet_config(data)
    ctl = FormationContainmentController(build_graph(cfg), build_mission(cfg), cfg.controller)
    out = ctl.step(0.0, _state(cfg), 0.01)
    assert abs(abs(out.desired[2, 3]) - np.pi) < 1e-9  # midway across +-pi is pi, not 0
    assert abs(abs(out.error[2, 3]) - np.pi) < 1e-9


def test_commands_respect_limits_and_bad_neighbour_states_become_hover(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    ctl = FormationContainmentController(graph, mission, paper.controller)
    state = _state(paper)
    state.position[graph.leader_index] += 50.0  # absurd errors
    lim = paper.controller.limits
    for k in range(20):
        out = ctl.step(0.01 * k, state, 0.01)
        assert (
            np.hypot(out.acceleration[:, 0], out.acceleration[:, 1]) <= lim.max_acc_xy_m_s2 + 1e-9
        ).all()
        assert (out.acceleration[:, 2] <= lim.max_acc_up_m_s2 + 1e-9).all()
        assert (out.acceleration[:, 2] >= -lim.max_acc_down_m_s2 - 1e-9).all()
        assert (np.abs(out.yaw_rate) <= lim.max_yaw_rate_rad_s + 1e-9).all()
    state.position[graph.leader_index[0]] = np.nan  # a corrupt neighbour state
    gains_before = ctl.gains.copy()
    out = ctl.step(1.0, state, 0.01)
    assert np.isfinite(out.acceleration).all() and np.isfinite(out.yaw_rate).all()
    f = graph.follower_index
    hit = np.isnan(out.sigma[f]).any(axis=1)
    assert hit.any()
    np.testing.assert_allclose(out.acceleration[f[hit]], 0.0)  # hover, not NaN
    np.testing.assert_array_equal(ctl.gains[f[hit]], gains_before[f[hit]])  # gains untouched


def test_hold_step_brings_a_vehicle_to_its_hold_target(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    ctl = FormationContainmentController(graph, mission, paper.controller, agents=[0])
    s = _state(paper)
    s.position[0] = [0.5, -0.5, 1.0]
    target = np.array([[0.0, 0.0, 1.5, 0.3]])
    dt = 0.01
    for _ in range(800):
        out = ctl.hold_step(s, target, dt)
        s.velocity[0] += dt * out.acceleration[0]
        s.position[0] += dt * s.velocity[0]
        s.yaw_rate[0] = out.yaw_rate[0]
        s.yaw[0] += dt * out.yaw_rate[0]
    np.testing.assert_allclose(s.position[0], target[0, :3], atol=0.01)
    assert abs(s.yaw[0] - 0.3) < 0.01
    np.testing.assert_allclose(out.desired, target)
