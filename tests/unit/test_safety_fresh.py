"""Issue 12's relaxation, attacked: a broadcast command known to hold for one tick.

Each vehicle runs its own filter on what a lockstep companion hears: the neighbours' states
stamped one tick earlier with the commands they sent then, and, for a lost packet, the older
one (then the worst case applies again). The plant is the filter's own model, dead time and lag
per axis, with a disturbance within its bound on the lag's input, integrated at 1 ms. The laws
are adversarial: every tick each vehicle jumps to a new full-range command aimed at a random
other vehicle, so a neighbour's command is never the one it sent before.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.config.schema import CommandLimits
from companion.control.formation_containment import FleetState
from companion.control.safety import SafetyFilter, SafetySettings

LIMITS = CommandLimits()
SAFETY_M = 0.2
DT, PHYSICS = 0.01, 10  # control tick, physics steps per tick


class _Plant:
    """Dead time + first-order lag per axis, y'' = u(t - theta) + d exactly (T > 0)."""

    def __init__(self, position: np.ndarray, velocity: np.ndarray, s: SafetySettings) -> None:
        self.p, self.v = position.copy(), velocity.copy()
        self.a = np.zeros_like(position)
        self.lag = np.array([s.actuation_lag_s, s.actuation_lag_s, s.actuation_lag_z_s])
        self.delay = np.array([s.actuation_delay_s, s.actuation_delay_s, s.actuation_delay_z_s])
        self.sent: list[tuple[float, np.ndarray]] = [(-1.0, np.zeros_like(position))]

    def command_at(self, t: float) -> np.ndarray:
        out = np.empty_like(self.p)
        for d in range(3):
            at = t - self.delay[d]
            u = next(c for s, c in reversed(self.sent) if s <= at + 1e-12)
            out[:, d] = u[:, d]
        return out

    def run(self, t0: float, u: np.ndarray, push: np.ndarray) -> None:
        self.sent.append((t0, u.copy()))
        h = DT / PHYSICS
        for k in range(PHYSICS):
            target = self.command_at(t0 + k * h) + push
            lagged = self.lag > 0
            self.a[:, lagged] += (target[:, lagged] - self.a[:, lagged]) * (
                -np.expm1(-h / self.lag[lagged])
            )
            self.a[:, ~lagged] = target[:, ~lagged]
            self.p += self.v * h + 0.5 * self.a * h * h
            self.v += self.a * h


def _limited(u: np.ndarray) -> np.ndarray:
    out = u.copy()
    horizontal = np.hypot(out[:, 0], out[:, 1])
    out[:, :2] *= np.minimum(1.0, LIMITS.max_acc_xy_m_s2 / np.maximum(horizontal, 1e-12))[:, None]
    out[:, 2] = np.clip(out[:, 2], -LIMITS.max_acc_down_m_s2, LIMITS.max_acc_up_m_s2)
    return out


def _fly(n: int, seed: int, loss: float, hold: float, seconds: float = 3.0):
    """-> (closest centre distance, fraction of (receiver, neighbour, tick) states fresh)."""
    s = SafetySettings(command_hold_s=hold)
    rng = np.random.default_rng(seed)
    angles = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 0.5, n)
    radius = rng.uniform(0.35, 0.8)
    position = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), 2 + 0 * angles])
    plant = _Plant(position, rng.uniform(-0.5, 0.5, (n, 3)) * [1, 1, 0.2], s)
    filters = [SafetyFilter(s, LIMITS, SAFETY_M) for _ in range(n)]
    sent = np.zeros((n, 3))
    # what receiver r last heard of each vehicle: stamp, position, velocity, command
    heard = [
        [(0.0, plant.p[j].copy(), plant.v[j].copy(), sent[j].copy()) for j in range(n)]
        for _ in range(n)
    ]
    closest, fresh, total = np.inf, 0, 0
    push = np.zeros((n, 3))
    target = (np.arange(n) + 1) % n
    for k in range(int(seconds / DT)):
        t = k * DT
        if k % 20 == 0:  # each chases another at full thrust, a new one now and then
            target = (np.arange(n) + rng.integers(1, n, n)) % n
        aim = plant.p[target] - plant.p
        aim /= np.maximum(np.linalg.norm(aim, axis=1, keepdims=True), 1e-9)
        nominal = _limited(4.0 * aim + rng.normal(0, 1.5, (n, 3)))  # a new command every tick
        out = np.empty((n, 3))
        for r in range(n):
            state, ages = FleetState.zeros(n), np.zeros(n)
            for j in range(n):
                stamp, p, v, c = (t, plant.p[j], plant.v[j], sent[j]) if j == r else heard[r][j]
                state.position[j], state.velocity[j], state.acceleration[j, :3] = p, v, c
                ages[j] = t - stamp
            u, _ = filters[r].filter(t, [r], state, ages, nominal[r : r + 1])
            fresh += int(filters[r].last_fleet.fresh.sum())
            total += n - 1
            out[r] = u[0]
        for r in range(n):  # this tick's packets, each lost independently per receiver
            for j in range(n):
                if j != r and rng.random() >= loss:
                    heard[r][j] = (t, plant.p[j].copy(), plant.v[j].copy(), out[j].copy())
        sent = out
        if k % 25 == 0:  # a new disturbance within the bound, per vehicle
            push = rng.normal(0, 1, (n, 3))
            push *= s.disturbance_m_s2 * rng.uniform(0, 1, (n, 1))
            push /= np.maximum(np.linalg.norm(push, axis=1, keepdims=True), 1e-12)
            push *= s.disturbance_m_s2
        plant.run(t, out, push)
        d = np.linalg.norm(plant.p[:, None] - plant.p[None], axis=-1)
        closest = min(closest, float(d[np.triu_indices(n, 1)].min()))
    return closest, fresh / max(total, 1)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(2, 4), st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.1, 0.3]))
def test_adversarial_fleets_on_a_lossy_mesh_keep_the_safety_distance(n, seed, loss):
    closest, fresh = _fly(n, seed, loss, hold=DT)
    assert closest >= SAFETY_M + SafetySettings().margin_m - 0.01, (closest, fresh)  # 10 ms ZOH
    if loss == 0.0:
        assert fresh > 0.8  # the relaxation was in force, not skipped


def test_the_relaxation_is_in_force_on_a_clean_mesh_and_gone_under_loss():
    """Fresh states are what the hold buys; a lost packet falls back to the worst case, and the
    estimate's residual lag keeps a vehicle out of it for a while after."""
    _, clean = _fly(3, 1, 0.0, hold=DT, seconds=1.0)
    _, lossy = _fly(3, 1, 0.3, hold=DT, seconds=1.0)
    _, none = _fly(3, 1, 0.0, hold=0.0, seconds=1.0)
    assert clean > 0.7 and lossy < 0.5 * clean and none == 0.0


def test_a_fresh_state_is_extrapolated_exactly_and_a_stale_one_with_the_worst_case():
    """With the own vehicle fresh (age 0) and a neighbour one tick old, the rows of the fresh
    neighbour carry only the disturbance over its age; one tick more, the full change."""
    s = SafetySettings(command_hold_s=DT)
    f = SafetyFilter(s, LIMITS, SAFETY_M)
    state = FleetState.zeros(2)
    state.position[1, 0] = 1.0
    for k in range(60):  # long enough for the model's start-up assumption to decay
        f.filter(k * DT, [0], state, np.array([0.0, DT]), np.zeros((1, 3)))
    assert f.last_fleet.fresh.tolist() == [False, True]
    fresh_h = f.rows([0], f.last_fleet).h[0, 1]
    keep_out = SAFETY_M + s.margin_m
    lag_p = f.last_fleet.lag_error[1, 1] + f.last_fleet.lag_error[1, 0] * DT
    want = 1.0 - (keep_out + 0.5 * s.disturbance_m_s2 * DT**2 + lag_p) ** 2
    assert np.isclose(fresh_h, want, rtol=0, atol=1e-12)
    f.filter(60 * DT, [0], state, np.array([0.0, 2 * DT]), np.zeros((1, 3)))  # a lost packet
    assert not f.last_fleet.fresh[1]
    stale_h = f.rows([0], f.last_fleet).h[0, 1]
    change = f.command_change_m_s2 + s.disturbance_m_s2
    assert np.isclose(stale_h, 1.0 - (keep_out + 0.5 * change * (2 * DT) ** 2) ** 2)
    f.filter(61 * DT, [0], state, np.array([0.0, DT]), np.zeros((1, 3)))
    assert not f.last_fleet.fresh[1]  # the unknown command is still in the model's dead time


@pytest.mark.parametrize("hold", [0.0, DT])
def test_without_a_hold_nothing_is_fresh_and_the_rows_are_the_old_ones(hold):
    """command_hold_s = 0 (realtime) reproduces the worst case everywhere."""
    base = SafetySettings()
    s = dataclasses.replace(base, command_hold_s=hold)
    rng = np.random.default_rng(4)
    f, g = SafetyFilter(s, LIMITS, SAFETY_M), SafetyFilter(base, LIMITS, SAFETY_M)
    for k in range(80):
        state = FleetState.zeros(4)
        state.position[:] = rng.normal(0, 0.6, (4, 3))
        state.velocity[:] = rng.normal(0, 0.5, (4, 3))
        state.acceleration[:, :3] = _limited(rng.normal(0, 2, (4, 3)))
        ages = np.array([0.0, DT, DT, 2 * DT])
        a = f.filter(k * DT, [0], state, ages, np.zeros((1, 3)))[0]
        b = g.filter(k * DT, [0], state, ages, np.zeros((1, 3)))[0]
        if hold == 0.0:
            assert a.tobytes() == b.tobytes()
            assert not f.last_fleet.fresh.any()
    if hold:
        assert f.last_fleet.fresh.tolist() == [False, True, True, False]
