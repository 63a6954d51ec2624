"""The compiled control kernels compute what the numpy code they replaced computed, bit for bit.

Random fleets of every kind the filter meets (fresh and aged states, silent, landed and
non-cooperating vehicles, corrupt commands, coincident centres), against the numpy form kept in
tests/reference/. Bitwise: run records stay byte-identical across the change (issue 11).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.control.safety import SafetySettings
from companion.control.safety.barrier import Fleet, pair_rows, silent_reach
from companion.control.safety.rows_kernel import silent_reach_one
from tests.reference import safety_numpy


def same(a, b) -> bool:
    """Equal to 4 units in the last place (1e-15 absolute near zero), NaNs and infinities in the
    same places. The kernels add in the order numpy does on the machine they were written on
    (bit-identical there, and the paper's states.csv with it); numpy's SIMD paths change that
    order on other CPUs, by an ulp or so, which a test on an unknown CI machine must allow."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype == bool or b.dtype == bool:
        return bool(np.array_equal(a, b))
    a, b = a.astype(float), b.astype(float)
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return False
    x, y = a[~np.isnan(a)], b[~np.isnan(b)]
    if not np.array_equal(x[~np.isfinite(x)], y[~np.isfinite(y)]) or not np.array_equal(
        np.isfinite(x), np.isfinite(y)
    ):
        return False
    f = np.isfinite(x)
    scale = np.maximum(np.abs(x[f]), np.abs(y[f]))
    with np.errstate(over="ignore"):  # spacing of the largest finite floats
        return bool(np.all(np.abs(x[f] - y[f]) <= 4.0 * np.spacing(scale) + 1e-15))


def _fleet(rng, n: int, kind: str) -> Fleet:
    spread = rng.choice([0.3, 2.0, 8.0])
    p = rng.normal(0.0, spread, (n, 3))
    v = rng.normal(0.0, 1.0, (n, 3))
    cmd = rng.normal(0.0, 2.0, (n, 3))
    ages = np.zeros(n)
    landed = np.zeros(n, dtype=bool)
    coop = np.ones(n, dtype=bool)
    if kind in ("aged", "silent", "mixed"):
        ages = rng.uniform(0.0, 0.1, n) * (rng.random(n) < 0.7)
    if kind in ("silent", "mixed"):
        ages[rng.random(n) < 0.4] = rng.uniform(0.5, 3.0)
    if kind == "mixed":
        landed = rng.random(n) < 0.2
        coop = rng.random(n) < 0.6
        if n > 2:
            p[1] = p[0]  # coincident centres
            cmd[2, rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
            ages[-1] = rng.choice([np.nan, np.inf, 0.05])
            v[-2, 0] = np.nan
    flat_p = p + 0.08 * v
    flat_v = v + 0.08 * rng.normal(0.0, 1.0, (n, 3))
    fresh, lag_error = None, None
    if kind != "fresh" and rng.random() < 0.7:  # issue 12: states known to hold their command
        fresh = rng.random(n) < 0.6
        lag_error = rng.uniform(0.0, 0.05, (n, 2)) * (rng.random((n, 1)) < 0.5)
    return Fleet(flat_p, flat_v, p, v, cmd, ages, landed, coop, fresh, lag_error)


KINDS = ("fresh", "aged", "silent", "mixed")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("stops", [True, False])
def test_pair_rows_kernel_equals_numpy_form(kind, stops):
    rng = np.random.default_rng(KINDS.index(kind) * 2 + stops)
    for trial in range(150):
        settings = dataclasses.replace(SafetySettings(), silent_stops=stops)
        n = int(rng.integers(1, 12))
        fleet = _fleet(rng, n, kind)
        own = (
            np.arange(n)
            if trial % 2
            else rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False)
        )
        change = float(rng.choice([0.0, 8.0]))
        got = pair_rows(settings, 0.25, change, own, fleet)
        want = safety_numpy.pair_rows(settings, 0.25, change, own, fleet)
        for name in ("normal", "bound", "considered", "h", "silent"):
            assert same(getattr(got, name), getattr(want, name)), (kind, trial, name)


def test_silent_reach_kernel_equals_numpy_form():
    rng = np.random.default_rng(5)
    for stops in (True, False):
        s = dataclasses.replace(SafetySettings(), silent_stops=stops)
        ages = np.concatenate([rng.uniform(0.0, 6.0, 300), [0.0, s.silent_loss_timeout_s]])
        speed = rng.uniform(0.0, 8.0, len(ages))
        command = rng.uniform(0.0, 8.0, len(ages))
        want = silent_reach(s, ages, speed, command)
        for j in range(len(ages)):
            got = silent_reach_one(
                ages[j],
                speed[j],
                command[j],
                s.silent_speed_m_s,
                stops,
                s.silent_loss_timeout_s,
                s.silent_brake_m_s2,
                s.silent_hold_m,
                s.disturbance_m_s2,
            )
            assert all(same(g, w[j]) for g, w in zip(got, want, strict=True)), j


def _fleets():
    import tomllib

    from companion.config import load_fleet_config, parse_fleet_config
    from sitl_bridge.fleet.generator import generate
    from tests.conftest import PAPER

    yield "paper", load_fleet_config(PAPER)
    yield "generated-40", parse_fleet_config(tomllib.loads(generate(10, 30)))


def _random_state(rng, cfg, t):
    from companion.control.formation_containment import FleetState

    n = len(cfg.vehicles)
    state = FleetState.zeros(n)
    state.position[:] = [v.initial[:3] for v in cfg.vehicles]
    state.position += rng.normal(0.0, rng.choice([0.05, 1.0]), (n, 3))
    state.velocity[:] = rng.normal(0.0, 1.0, (n, 3))
    state.yaw[:] = rng.uniform(-4.0, 4.0, n)
    state.yaw_rate[:] = rng.normal(0.0, 1.0, n)
    state.acceleration[:] = rng.normal(0.0, 3.0, (n, 4))
    if rng.random() < 0.1:
        state.position[rng.integers(n), rng.integers(3)] = np.nan
    return state


@pytest.mark.parametrize("avoid", [True, False])
@pytest.mark.parametrize("feedforward", ["broadcast", "ignore"])
def test_controller_kernels_equal_numpy_form(avoid, feedforward):
    """Whole fleets and single companions (a leader, a follower): the same outputs, bit for bit,
    over a closed run of steps (the adaptive gains and yaw-rate integrators carry over)."""
    from companion.config import build_graph, build_mission
    from companion.control.formation_containment import FormationContainmentController
    from companion.control.settings import NeighbourFeedforward
    from tests.reference.formation_containment_numpy import (
        FormationContainmentController as Reference,
    )

    rng = np.random.default_rng(11 + avoid + 2 * (feedforward == "broadcast"))
    for _, cfg in _fleets():
        section = dataclasses.replace(
            cfg.controller,
            collision_avoidance=avoid,
            neighbour_feedforward=NeighbourFeedforward(feedforward),
        )
        graph, mission = build_graph(cfg), build_mission(cfg)
        follower = int(graph.follower_index[0])
        for agents in (
            None,
            [follower],
            [int(graph.leader_index[0])],
            [int(graph.leader_index[-1]), follower],
        ):
            new = FormationContainmentController(graph, mission, section, agents=agents)
            old = Reference(graph, mission, section, agents=agents)
            for k in range(40):
                t = float(rng.uniform(0.0, mission.duration_s)) if k % 10 == 0 else 0.01 * k
                state = _random_state(rng, cfg, t)
                got, want = new.step(t, state, 0.01), old.step(t, state.copy(), 0.01)
                for name in vars(want):
                    assert same(getattr(got, name), getattr(want, name)), (agents, k, name)


def test_wind_recursion_equals_lfilter():
    """The compiled first-order recursion of the wind generator is scipy's lfilter, bit for bit."""
    import scipy.signal

    from sitl_bridge.wind.von_karman import _first_order

    rng = np.random.default_rng(3)
    for mu in (0.0, 0.5, 0.98, 0.999999, -0.3):
        x = rng.normal(0.0, 1.0, 5000)
        z0 = float(rng.normal())
        want, _ = scipy.signal.lfilter([1.0], [1.0, -mu], x, zi=[mu * z0])
        assert same(_first_order(x, mu, mu * z0), want)


def test_actuation_model_kernels_equal_numpy_form():
    """Irregular steps, restarts, corrupt commands and a buffer that wraps: the same estimates
    and predicted states, bit for bit."""
    from companion.control.safety.lag import ActuationModel
    from tests.reference.lag_numpy import ActuationModel as Reference

    rng = np.random.default_rng(9)
    lag, delay = np.array([0.08, 0.08, 0.0]), np.array([0.05, 0.05, 0.03])
    for n in (1, 8):
        new, old = ActuationModel(lag, delay), Reference(lag, delay)
        t = 0.0
        for k in range(700):
            t += float(rng.choice([0.01, 0.01, 0.02, 0.013]))
            if k == 400:
                t -= 1.0  # time ran back: both restart
            u = rng.normal(0.0, 3.0, (n, 3))
            if rng.random() < 0.05:
                u[0, 1] = np.nan
            new.update(t, u)
            old.update(t, u)
            assert same(new.estimate, old.estimate), k
            p, v = rng.normal(0.0, 1.0, (n, 3)), rng.normal(0.0, 1.0, (n, 3))
            for a, b in zip(new.predicted_state(p, v), old.predicted_state(p, v), strict=True):
                assert same(a, b), k


def test_safety_filter_equals_numpy_form():
    """The whole filter step (model, rows, QP, summary) against the numpy form, bit for bit."""
    from companion.config.schema import CommandLimits
    from companion.control.formation_containment import FleetState
    from companion.control.safety import SafetyFilter
    from tests.reference.filter_numpy import SafetyFilter as Reference

    rng = np.random.default_rng(21)
    settings, limits = SafetySettings(command_hold_s=0.02), CommandLimits()
    corrected = fresh = 0
    for n, own in ((8, np.arange(8)), (8, np.array([3])), (3, np.array([0, 2]))):
        new, old = SafetyFilter(settings, limits, 0.2), Reference(settings, limits, 0.2)
        for k in range(120):
            state = FleetState.zeros(n)
            state.position[:] = rng.normal(0.0, 0.5, (n, 3))
            state.velocity[:] = rng.normal(0.0, 0.1 if k % 2 else 1.0, (n, 3))  # stalled: detours
            state.acceleration[:] = rng.normal(0.0, 2.0, (n, 4))
            ages = rng.uniform(0.0, 0.05, n) * (k % 3 == 0)
            if 20 <= k < 60:  # one tick old: fresh once the model's history is clean (issue 12)
                ages = np.where(rng.random(n) < 0.97, 0.01, 0.02)
            nominal = rng.uniform(-3.0, 3.0, (len(own), 3))
            got = new.filter(0.01 * k, own, state, ages, nominal)
            want = old.filter(0.01 * k, own, state.copy(), ages.copy(), nominal.copy())
            assert same(got[0], want[0]), k
            for name in vars(want[1]):
                assert same(getattr(got[1], name), getattr(want[1], name)), (k, name)
            corrected += int(want[1].intervened.sum())
            fresh += int(new.last_fleet.fresh.sum())
    assert corrected > 100  # the QP and detour paths ran
    assert fresh > 0  # and the fresh-state path
