"""The actuation model: its prediction is exact for a dead-time + first-order-lag vehicle, and
the ``[safety]`` table is read with one-line errors naming the key."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import ConfigError, parse_fleet_config
from companion.control.safety import FilterKind, SafetySettings
from companion.control.safety.lag import ActuationModel
from companion.safety_settings import parse_safety_section
from tests.conftest import minimal_fleet


def _vehicle(commands, dt, lag, delay, steps_per_dt=20):
    """Ground truth: p'' = a, a' = (u(t - delay) - a) / lag, integrated finely."""
    h = dt / steps_per_dt
    p, v, a = np.zeros(3), np.zeros(3), np.array(commands[0], dtype=float)
    history = []
    for k, u in enumerate(commands):
        for m in range(steps_per_dt):
            t = k * dt + m * h
            history.append((t, np.asarray(u, dtype=float)))
            delayed = np.array(
                [
                    next((c for s, c in reversed(history) if s <= t - delay[x] + 1e-12),
                         np.asarray(commands[0], dtype=float))[x]
                    for x in range(3)
                ]
            )  # fmt: skip
            a_dot = np.where(lag > 0, (delayed - a) / np.where(lag > 0, lag, 1.0), 0.0)
            a = np.where(lag > 0, a + h * a_dot, delayed)
            v = v + h * a
            p = p + h * v
    return p, v, a


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_prediction_matches_the_vehicle_one_dead_time_later(seed):
    rng = np.random.default_rng(seed)
    dt, lag, delay = 0.01, np.array([0.08, 0.08, 0.0]), np.array([0.05, 0.05, 0.03])
    commands = rng.uniform(-4, 4, (40, 3)).repeat(3, axis=0)  # held for 30 ms each
    model = ActuationModel(lag, delay)
    k_now = 90
    for k in range(k_now + 1):
        model.update(k * dt, commands[max(k - 1, 0)][None])
    p, v, _ = _vehicle(commands[:k_now], dt, lag, delay)
    y, y_dot = model.predicted_state(p[None], v[None])
    # Hold the command for one dead time more: the truth theta later, seen through y = p + T v.
    later = np.vstack([commands[:k_now], np.repeat(commands[k_now - 1][None], 5, axis=0)])
    for axis in range(3):
        steps = round(delay[axis] / dt)
        p_l, v_l, a_l = _vehicle(later[: k_now + steps], dt, lag, delay)
        assert y[0, axis] == pytest.approx(p_l[axis] + lag[axis] * v_l[axis], abs=1.5e-3)
        assert y_dot[0, axis] == pytest.approx(v_l[axis] + lag[axis] * a_l[axis], abs=2e-3)


def test_a_steady_vehicle_is_predicted_to_keep_its_acceleration():
    model = ActuationModel(np.array([0.08, 0.08, 0.0]), np.array([0.05, 0.05, 0.03]))
    u = np.array([[1.0, -2.0, 0.5]])
    for k in range(20):
        model.update(0.01 * k, u)
    y, y_dot = model.predicted_state(np.zeros((1, 3)), np.zeros((1, 3)))
    lag, delay = model.lag, model.delay
    np.testing.assert_allclose(model.estimate, u)
    np.testing.assert_allclose(y_dot[0], lag * u[0] + u[0] * delay)
    np.testing.assert_allclose(y[0], lag * delay * u[0] + 0.5 * u[0] * delay**2)
    model.reset()
    assert model.estimate is None


def _config(safety: dict):
    data = minimal_fleet()
    data["safety"] = safety
    return parse_fleet_config(data)


def test_defaults_and_a_full_table_parse():
    config = _config({})
    tick = 1.0 / config.controller.rate_hz  # COM_OF_LOSS_T (PX4 default 1 s) plus one tick
    assert parse_safety_section(config) == SafetySettings(silent_loss_timeout_s=1.0 + tick)
    s = parse_safety_section(_config({"filter": "off", "k1": 2, "polygon_sides": 24}))
    assert s.filter is FilterKind.OFF and not s.enabled and s.k1 == 2.0 and s.polygon_sides == 24


def test_a_broadcast_is_known_to_hold_one_period_only_where_ticks_are_exact():
    config = _config({})
    tick = 1.0 / config.controller.rate_hz
    assert parse_safety_section(config).command_hold_s == 0.0  # realtime: a tick may run late
    assert parse_safety_section(config, exact_ticks=True).command_hold_s == tick
    half = _config({"command_hold_s": 0.5 * tick})
    assert parse_safety_section(half).command_hold_s == 0.5 * tick
    assert parse_safety_section(half, exact_ticks=True).command_hold_s == 0.5 * tick
    with pytest.raises(ConfigError) as err:  # the next tick sends a new command
        parse_safety_section(_config({"command_hold_s": 2 * tick}), exact_ticks=True)
    assert "safety.command_hold_s: must be <=" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ({"filter": "maybe"}, "safety.filter: must be one of 'cbf', 'off'"),
        ({"k1": -1.0}, "safety.k1: must be > 0"),
        ({"share": 1.5}, "safety.share: must be <= 1"),
        ({"polygon_sides": 4}, "safety.polygon_sides: must be >= 8"),
        ({"polygon_sides": 16.5}, "safety.polygon_sides: expected an integer"),
        ({"actuation_delay_s": 3.0}, "safety.actuation_delay_s: must be <= 1"),
        ({"margin": 0.1}, "safety.margin: unknown key"),
        ({"radius_m": 0.2}, "safety.radius_m: must exceed safety_distance_m + margin_m"),
        ({"disturbance_m_s2": "high"}, "safety.disturbance_m_s2: expected a number"),
    ],
)
def test_bad_safety_tables_fail_in_one_line_naming_the_key(table, fragment):
    with pytest.raises(ConfigError) as err:
        parse_safety_section(_config(table))
    assert fragment in str(err.value) and "\n" not in str(err.value)
