"""The one step pipeline both runners call: law → last-line check → safety filter → broadcast."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import build_graph, build_mission, load_fleet_config
from companion.control.formation_containment import FleetState, FormationContainmentController
from companion.control.safety import SafetyFilter
from companion.control.step import ControlStep, last_line
from companion.safety_settings import parse_safety_section
from tests.conftest import PAPER


@pytest.fixture(scope="module")
def paper():
    return load_fleet_config(PAPER)


def _filter(cfg) -> SafetyFilter:
    return SafetyFilter(
        parse_safety_section(cfg), cfg.controller.limits, cfg.fleet.safety_distance_m
    )


def _crowded(cfg, rng) -> FleetState:
    """Every vehicle packed into two metres, moving: the filter has work to do."""
    n = len(cfg.vehicles)
    s = FleetState.zeros(n)
    s.position[:] = rng.uniform(-1.0, 1.0, (n, 3)) + np.array([0.0, 0.0, 5.0])
    s.velocity[:] = rng.normal(0, 1.0, (n, 3))
    s.yaw[:] = rng.uniform(-np.pi, np.pi, n)
    s.acceleration[:] = rng.normal(0, 1.0, (n, 4))
    return s


def test_one_vehicle_step_equals_its_row_of_the_fleet_step(paper):
    """What a companion's pipeline sends is what ``fleet sim``'s batched pipeline sends for it."""
    graph, mission = build_graph(paper), build_mission(paper)
    n = len(paper.vehicles)
    fleet = ControlStep(
        FormationContainmentController(graph, mission, paper.controller), _filter(paper), check=True
    )
    singles = [
        ControlStep(
            FormationContainmentController(graph, mission, paper.controller, agents=[k]),
            _filter(paper),
            check=True,
        )
        for k in range(n)
    ]
    rng = np.random.default_rng(7)
    ages = np.full(n, 0.01)
    intervened = 0
    for k in range(30):
        t = 0.01 * k
        state = _crowded(paper, rng)
        whole = fleet.command(t, fleet.law(t, state, 0.01), state, ages)
        intervened += int(whole.safety.intervened.sum())
        for i, single in enumerate(singles):
            own = single.command(t, single.law(t, state, 0.01), state, ages)
            # the law agrees to rounding (its matrix products differ in shape), so does the rest
            np.testing.assert_allclose(own.command[0], whole.command[i], atol=1e-9)
            np.testing.assert_allclose(own.yaw_rate[0], whole.yaw_rate[i], atol=1e-9)
    assert intervened > 0, "the crowded states should make the filter intervene"


def test_broadcast_is_the_filtered_acceleration_with_the_laws_yaw(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    step = ControlStep(
        FormationContainmentController(graph, mission, paper.controller),
        _filter(paper),
        check=False,
    )
    state = _crowded(paper, np.random.default_rng(8))
    out = step.law(0.0, state, 0.01)
    law_command = out.command.copy()
    result = step.command(0.0, out, state, np.full(len(paper.vehicles), 0.01))
    np.testing.assert_array_equal(result.command[:, :3], result.acceleration)
    np.testing.assert_array_equal(result.command[:, 3], law_command[:, 3])
    np.testing.assert_array_equal(out.command, law_command)  # the law's output is not touched
    assert (result.acceleration != law_command[:, :3]).any()


def test_without_a_filter_the_law_command_goes_out_unchanged(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    step = ControlStep(
        FormationContainmentController(graph, mission, paper.controller), None, check=False
    )
    state = _crowded(paper, np.random.default_rng(9))
    out = step.law(0.0, state, 0.01)
    result = step.command(0.0, out, state, np.zeros(len(paper.vehicles)))
    assert result.safety is None
    np.testing.assert_array_equal(result.command, out.command)
    np.testing.assert_array_equal(result.yaw_rate, out.yaw_rate)


def test_last_line_replaces_non_finite_rows_and_clips_the_rest(paper):
    lim = paper.controller.limits
    acc = np.array([[np.nan, 0.0, 0.0], [30.0, 40.0, 99.0], [0.1, 0.2, -99.0]])
    rate = np.array([0.5, 99.0, -np.inf])
    out, yaw, replaced = last_line(acc, rate, lim)
    assert replaced.tolist() == [True, False, True]
    np.testing.assert_array_equal(out[0], 0.0)
    np.testing.assert_array_equal(out[2], 0.0)
    assert yaw[0] == 0.0 and yaw[2] == 0.0
    assert np.hypot(*out[1, :2]) == pytest.approx(lim.max_acc_xy_m_s2)
    np.testing.assert_allclose(out[1, :2] / np.hypot(*out[1, :2]), [0.6, 0.8])
    assert out[1, 2] == lim.max_acc_up_m_s2
    assert yaw[1] == lim.max_yaw_rate_rad_s
    assert np.isnan(acc[0, 0])  # the input is not modified


def test_hold_flies_the_same_law_about_the_target(paper):
    graph, mission = build_graph(paper), build_mission(paper)
    ctl = FormationContainmentController(graph, mission, paper.controller, agents=[5])
    state = _crowded(paper, np.random.default_rng(10))
    target = np.array([[state.position[5, 0] + 1.0, state.position[5, 1], 5.0, 0.0]])
    out = ControlStep(ctl, None, check=True).law(0.0, state, 0.01, hold=target)
    np.testing.assert_array_equal(out.desired, target)
    assert out.acceleration[0, 0] > 0.0  # towards the target
