"""The safety filter's promises, checked on random fleets (hypothesis) and small closed loops.

The barrier condition is recomputed here from its definition (h = |y|^2 - R^2 on the lag-free
predicted state, psi2 = h'' + (k1 + k2) h' + k1 k2 h with the worst-case disturbance), not read
back from the filter's own rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.config import parse_fleet_config
from companion.config.schema import CommandLimits
from companion.control.formation_containment import FleetState
from companion.control.safety import SafetyFilter, SafetySettings
from companion.safety_settings import parse_safety_section
from tests.conftest import minimal_fleet

LIMITS = CommandLimits()
SAFETY_M = 0.2
TOL = 1e-6


def _state(position, velocity, command) -> FleetState:
    n = len(position)
    state = FleetState.zeros(n)
    state.position[:] = position
    state.velocity[:] = velocity
    state.acceleration[:, :3] = command
    return state


def _limited(raw: np.ndarray) -> np.ndarray:
    """Random commands squeezed inside the limits (what the controller's limiter hands over)."""
    out = np.array(raw, dtype=float)
    horizontal = np.hypot(out[:, 0], out[:, 1])
    scale = np.minimum(1.0, LIMITS.max_acc_xy_m_s2 / np.maximum(horizontal, 1e-12))
    out[:, :2] *= scale[:, None]
    out[:, 2] = np.clip(out[:, 2], -LIMITS.max_acc_down_m_s2, LIMITS.max_acc_up_m_s2)
    return out


def _within_limits(u: np.ndarray) -> bool:
    return bool(
        np.hypot(u[0], u[1]) <= LIMITS.max_acc_xy_m_s2 + TOL
        and -LIMITS.max_acc_down_m_s2 - TOL <= u[2] <= LIMITS.max_acc_up_m_s2 + TOL
    )


def _psi2(f: SafetyFilter, i: int, j: int, u_i: np.ndarray, u_j: np.ndarray) -> float:
    """The pair's second barrier level for commands (u_i, u_j), worst-case disturbance."""
    s, fleet = f.settings, f.last_fleet
    p = fleet.flat_position[i] - fleet.flat_position[j]
    v = fleet.flat_velocity[i] - fleet.flat_velocity[j]
    radius = SAFETY_M + s.margin_m
    h = p @ p - radius**2
    h_dot = 2.0 * p @ v
    worst = 2.0 * np.linalg.norm(p) * 2.0 * s.disturbance_m_s2
    h_ddot = 2.0 * v @ v + 2.0 * p @ (u_i - u_j) - worst
    return h_ddot + (s.k1 + s.k2) * h_dot + s.k1 * s.k2 * h


vectors = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


@st.composite
def fleets(draw, max_vehicles: int = 6):
    n = draw(st.integers(2, max_vehicles))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spread = draw(st.floats(0.3, 3.0))
    position = rng.uniform(-spread, spread, (n, 3)) + np.array([0.0, 0.0, 2.0])
    velocity = rng.uniform(-1.5, 1.5, (n, 3))
    command = _limited(rng.uniform(-5.0, 5.0, (n, 3)))
    nominal = _limited(rng.uniform(-5.0, 5.0, (n, 3)))
    return position, velocity, command, nominal


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fleets())
def test_filtered_commands_keep_every_barrier_row_and_the_limits(case):
    position, velocity, command, nominal = case
    f = SafetyFilter(SafetySettings(), LIMITS, SAFETY_M)
    own = np.arange(len(position))
    out, info = f.filter(0.0, own, _state(position, velocity, command), np.zeros(len(own)), nominal)
    rows = f.rows(own, f.last_fleet)
    residual = np.einsum("knd,kd->kn", -rows.normal, out) - rows.bound
    for r in own:
        assert _within_limits(out[r])
        if not info.infeasible[r]:
            assert (residual[r][rows.considered[r]] <= TOL).all()
    # Every cooperating pair that both vehicles could satisfy meets the barrier condition.
    for i in own:
        for j in own[own > i]:
            if not (info.infeasible[i] or info.infeasible[j]):
                assert _psi2(f, i, j, out[i], out[j]) >= -1e-5


@settings(max_examples=150, deadline=None)
@given(fleets())
def test_the_nominal_command_comes_back_bit_for_bit_unless_a_row_is_violated(case):
    position, velocity, command, nominal = case
    f = SafetyFilter(SafetySettings(), LIMITS, SAFETY_M)
    own = np.arange(len(position))
    out, info = f.filter(0.0, own, _state(position, velocity, command), np.zeros(len(own)), nominal)
    rows = f.rows(own, f.last_fleet)
    violated = (
        np.einsum("knd,kd->kn", -rows.normal, nominal) - rows.bound > 1e-9
    ) & rows.considered
    for r in own:
        if not violated[r].any():
            assert not info.intervened[r]
            assert out[r].tobytes() == nominal[r].tobytes()
        else:
            assert info.intervened[r] and info.correction[r] > 0.0


def test_far_slow_vehicles_are_left_alone_exactly():
    rng = np.random.default_rng(3)
    position = np.array([[0.0, 0.0, 2.0], [3.0, 0.0, 2.0], [0.0, 3.0, 2.0], [3.0, 3.0, 2.0]])
    velocity = rng.uniform(-0.1, 0.1, (4, 3))
    nominal = _limited(rng.uniform(-2.0, 2.0, (4, 3)))
    f = SafetyFilter(SafetySettings(), LIMITS, SAFETY_M)
    out, info = f.filter(
        0.0, np.arange(4), _state(position, velocity, nominal), np.zeros(4), nominal
    )
    assert out.tobytes() == nominal.tobytes()
    assert not info.intervened.any() and not info.active.any() and (info.considered == 3).all()


@settings(max_examples=12, deadline=None)
@given(
    st.integers(2, 4),
    st.integers(0, 2**32 - 1),
    st.floats(0.5, 2.5),
)
def test_double_integrators_pushed_together_never_come_closer_than_the_keep_out(n, seed, speed):
    """Closed loop on the filter's own model (no lag) with a random disturbance within bounds."""
    s = dataclasses.replace(
        SafetySettings(),
        actuation_delay_s=0.0,
        actuation_lag_s=0.0,
        actuation_delay_z_s=0.0,
        actuation_lag_z_s=0.0,
    )
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 0.3, n)
    position = np.column_stack([1.5 * np.cos(angles), 1.5 * np.sin(angles), 2 + np.zeros(n)])
    velocity = -speed * position * [1, 1, 0] / 1.5  # all heading for the centre
    f = SafetyFilter(s, LIMITS, SAFETY_M)
    keep_out = SAFETY_M + s.margin_m
    state, dt, closest = _state(position, velocity, np.zeros((n, 3))), 0.002, np.inf
    for k in range(int(3.0 / dt)):
        nominal = _limited(-4.0 * state.position * [1, 1, 0])  # everyone wants the centre
        acc, info = f.filter(k * dt, np.arange(n), state, np.zeros(n), nominal)
        assert not info.infeasible.any()
        push = rng.uniform(-1, 1, (n, 3))
        push *= s.disturbance_m_s2 / np.maximum(np.linalg.norm(push, axis=1, keepdims=True), 1.0)
        real = acc + push
        state.position += state.velocity * dt + 0.5 * real * dt * dt
        state.velocity += real * dt
        state.acceleration[:, :3] = acc
        d = np.linalg.norm(state.position[:, None] - state.position[None], axis=-1)
        closest = min(closest, d[np.triu_indices(n, 1)].min())
    assert closest >= keep_out - 2e-3  # Euler steps of 2 ms


def test_a_squeezed_vehicle_gets_the_least_violating_command_within_the_limits():
    # The middle vehicle is approached from both sides faster than it can satisfy both halves.
    position = np.array([[0.0, 0.0, 2.0], [0.0, 0.6, 2.0], [0.0, -0.6, 2.0]])
    velocity = np.array([[0.0, 0.0, 0.0], [0.0, -2.5, 0.0], [0.0, 2.5, 0.0]])
    nominal = np.array([[1.0, 0.0, 0.5], [0.0, -4.0, 0.0], [0.0, 4.0, 0.0]])
    f = SafetyFilter(SafetySettings(), LIMITS, SAFETY_M)
    out, info = f.filter(0.0, [0], _state(position, velocity, nominal), np.zeros(3), nominal[:1])
    assert info.infeasible[0] and info.intervened[0]
    u = out[0]
    assert _within_limits(u)
    rows = f.rows([0], f.last_fleet)
    a, b = -rows.normal[0, rows.considered[0]], rows.bound[0, rows.considered[0]]

    def shortfall(x):
        return float((np.maximum(a @ x - b, 0.0) ** 2).sum())

    rng = np.random.default_rng(0)
    samples = _limited(rng.uniform(-4.0, 4.0, (4000, 3)))
    assert shortfall(u) <= min(shortfall(x) for x in samples) + 1e-6
    # Symmetric squeeze: it neither flees into one neighbour nor stops climbing for nothing.
    assert abs(u[1]) < 1e-3 and u[2] > 0.4


def test_a_silent_vehicle_is_a_growing_ball_until_heard_again_or_declared_landed():
    position = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]])
    state = _state(position, np.zeros((2, 3)), np.zeros((2, 3)))
    settings_ = SafetySettings(silent_stops=False)  # a failsafe that may fly anywhere (Return)
    h = {}
    for age in (0.0, 0.4, 0.6, 0.8):
        f = SafetyFilter(settings_, LIMITS, SAFETY_M)
        _, info = f.filter(0.0, [0], state, np.array([0.0, age]), np.zeros((1, 3)))
        h[age] = float(info.min_h[0])
        assert info.silent[1] == (age > settings_.silent_after_s)
    keep_out = SAFETY_M + settings_.margin_m
    assert np.isclose(h[0.0], 1.0 - keep_out**2)
    # Heard but stale: it may have changed its acceleration by up to twice the limit since.
    change = f.command_change_m_s2 + settings_.disturbance_m_s2
    assert np.isclose(h[0.4], 1.0 - (keep_out + 0.5 * change * 0.4**2) ** 2)
    assert np.isclose(h[0.6], 1.0 - (keep_out + settings_.silent_speed_m_s * 0.6) ** 2)
    assert h[0.8] < h[0.6] < 0  # the ball has swallowed the own vehicle: it must flee
    f = SafetyFilter(settings_, LIMITS, SAFETY_M)
    out, info = f.filter(0.0, [0], state, np.array([0.0, 0.8]), np.zeros((1, 3)))
    assert out[0, 0] < -1.0  # away from where the silent vehicle was last heard
    f = SafetyFilter(settings_, LIMITS, SAFETY_M)
    out, info = f.filter(
        0.0, [0], state, np.array([0.0, 0.8]), np.zeros((1, 3)), landed=np.array([False, True])
    )
    assert info.considered[0] == 0 and not info.intervened[0]


def test_vehicles_beyond_the_radius_and_unheard_ones_are_not_considered():
    position = np.array([[0.0, 0.0, 2.0], [5.0, 0.0, 2.0], [7.0, 0.0, 2.0], [np.nan] * 3])
    state = _state(position, np.zeros((4, 3)), np.zeros((4, 3)))
    f = SafetyFilter(SafetySettings(radius_m=6.0), LIMITS, SAFETY_M)
    f.filter(0.0, [0], state, np.zeros(4), np.zeros((1, 3)))
    rows = f.rows([0], f.last_fleet)
    assert rows.considered[0].tolist() == [False, True, False, False]


def test_a_non_cooperating_vehicle_leaves_the_whole_constraint_to_the_other():
    position = np.array([[0.0, 0.0, 2.0], [0.7, 0.0, 2.0]])
    velocity = np.array([[0.8, 0.0, 0.0], [-0.8, 0.0, 0.0]])
    state = _state(position, velocity, np.zeros((2, 3)))
    bounds = {}
    for cooperative in (True, False):
        f = SafetyFilter(SafetySettings(), LIMITS, SAFETY_M)
        f.filter(0.0, [0], state, np.zeros(2), np.zeros((1, 3)),
                 cooperative=np.array([True, cooperative]))  # fmt: skip
        bounds[cooperative] = f.rows([0], f.last_fleet).bound[0, 1]
    assert bounds[True] < 0 and np.isclose(bounds[False], 2 * bounds[True])


def test_a_silent_vehicle_that_its_failsafe_stops_is_a_bounded_ball():
    """Hold or Land: the ball grows while the autopilot flies the last setpoint, then while it
    brakes, then stays; never faster than the speed limit; continuous throughout."""
    from companion.control.safety.barrier import silent_reach

    s = SafetySettings(silent_loss_timeout_s=1.0, silent_brake_m_s2=1.5, silent_hold_m=0.1)
    ages = np.linspace(0.0, 5.0, 2001)
    speed, command = np.full_like(ages, 0.5), np.full_like(ages, 0.3)
    reach, rate, accel = silent_reach(s, ages, speed, command)
    push = 0.3 + s.disturbance_m_s2
    v1 = 0.5 + push * 1.0
    final = 0.5 + 0.5 * push + v1**2 / (2 * 1.5) + 0.1
    assert np.all(np.diff(reach) >= -1e-12) and np.isclose(reach[-1], final)
    assert np.max(np.abs(np.diff(reach))) < s.silent_speed_m_s * (ages[1] - ages[0]) + 1e-9
    stop = 1.0 + max(v1 / 1.5, 0.5)
    smooth = (np.abs(ages - 1.0) > 0.01) & (np.abs(ages - stop) > 0.01)
    smooth[:5] = smooth[-5:] = False
    slope = np.gradient(reach, ages)
    assert np.allclose(slope[smooth], rate[smooth], atol=2e-2)  # R' is R's slope
    assert np.all(accel[ages > 1.0] == 0.0) and np.all(accel[ages < 1.0] == push)
    assert np.allclose(rate[ages > stop + 1e-3], 0.0, atol=1e-12)
    unbounded, _, _ = silent_reach(SafetySettings(silent_stops=False), ages, speed, command)
    assert np.allclose(unbounded, s.silent_speed_m_s * ages)
    fast, fast_rate, _ = silent_reach(s, ages, np.full_like(ages, 20.0), command)
    assert np.all(fast <= s.silent_speed_m_s * ages + 1e-12) and fast_rate.max() <= 6.0


def test_the_link_section_decides_whether_a_silent_vehicle_stops():
    base = minimal_fleet()
    assert parse_safety_section(parse_fleet_config(base)).silent_stops
    for action, stops in (("hold", True), ("land", True), ("return", False)):
        data = minimal_fleet()
        data["link"] = {"offboard_loss_action": action, "offboard_loss_timeout_s": 0.4}
        got = parse_safety_section(parse_fleet_config(data))
        assert got.silent_stops is stops
        assert np.isclose(got.silent_loss_timeout_s, 0.4 + 1.0 / data["controller"]["rate_hz"])
