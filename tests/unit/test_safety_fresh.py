"""Issue 12's relaxation, attacked: a broadcast command known to hold for one tick.

Each vehicle runs its own filter on what a lockstep companion hears: the neighbours' states
stamped at its previous tick with the commands they sent then, and, for a lost packet, the older
one (then the worst case applies again). The plant is the filter's own model, dead time and lag
per axis, with a disturbance within its bound on the lag's input, integrated at 1 ms. The laws
are adversarial: every tick each vehicle jumps to a new full-range command aimed at another
vehicle, so a neighbour's command is never the one it sent before; a vehicle whose packet is lost
turns against the command the receiver last heard; the disturbance pushes every vehicle towards
its nearest neighbour at the bound δ half the time.

Two checks, both from docs/safety.md "Fresh states":

* **the envelope** (steps 1-3 of the argument), every tick, for every state a filter calls
  fresh: its prediction extrapolated over the age lies within what the rows add for it of the
  prediction an oracle makes with every command known and the state of now: velocity within
  δ τ + the residual lag's term, position within ½ δ τ² + (T + θ) δ τ + the lag's term. The
  (T + θ) δ τ (about 1 mm per 10 ms) is the disturbance's drift of the predicted position
  against its own velocity, which the rows do not carry (``margin_m`` does; docs/safety.md).
  This is what fails when freshness is claimed wrongly, close pass or not.
* **the closest pass** of every pair stays within 1 cm of the keep-out (the 10 ms hold).

Draws vary the horizontal lag over {0, 0.08 s}: with T = 0.08 the worst-case comparison alone
already keeps a state stale while an unknown command is in the dead time, so the ``clean``
condition only shows with a short lag. Failures of three mutants of the relaxation, and the
run times, are recorded in docs/safety.md. ``QUADFLEET_FRESH_EXAMPLES=N`` runs N draws instead
of the short fixed-seed profile of ``make test``.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from companion.config.schema import CommandLimits
from companion.control.formation_containment import FleetState
from companion.control.safety import SafetyFilter, SafetySettings
from companion.control.safety.lag import ActuationModel

LIMITS = CommandLimits()
SAFETY_M = 0.2
DT, PHYSICS = 0.01, 10  # control tick, physics steps per tick
ENVELOPE_TOL = 1e-6
"""Slack of the envelope check, m and m/s (the plant's 1 ms integration against the model)."""
EXAMPLES = int(os.environ.get("QUADFLEET_FRESH_EXAMPLES", "0"))
"""0: the short derandomized profile; N > 0: N random draws (a longer hunt)."""


class _Plant:
    """Dead time + first-order lag per axis, y'' = u(t - theta) + d exactly."""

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
        """One tick in exact 1 ms pieces (dead times are whole milliseconds, so the delayed
        command is constant over each: the lag's response has a closed form)."""
        self.sent.append((t0, u.copy()))
        h = DT / PHYSICS
        lag = np.maximum(self.lag, 1e-300)
        decay = np.where(self.lag > 0, np.exp(-h / lag), 0.0)
        for k in range(PHYSICS):
            target = self.command_at(t0 + k * h) + push
            gap = self.a - target  # a(s) = target + gap e^(-s/T)
            dv = np.where(self.lag > 0, gap * lag * (1 - decay), 0.0)
            dp = np.where(self.lag > 0, gap * lag * (h - lag * (1 - decay)), 0.0)
            self.p += self.v * h + 0.5 * target * h * h + dp
            self.v += target * h + dv
            self.a = target + gap * decay


def _limited(u: np.ndarray) -> np.ndarray:
    out = u.copy()
    horizontal = np.hypot(out[:, 0], out[:, 1])
    out[:, :2] *= np.minimum(1.0, LIMITS.max_acc_xy_m_s2 / np.maximum(horizontal, 1e-12))[:, None]
    out[:, 2] = np.clip(out[:, 2], -LIMITS.max_acc_down_m_s2, LIMITS.max_acc_up_m_s2)
    return out


@dataclass(frozen=True)
class Draw:
    """One attack."""

    n: int
    """Vehicles."""
    seed: int
    """Starts, laws, losses and disturbances."""
    loss: float
    """Probability that a packet is lost, per receiver and sender."""
    hold: float = DT
    """``command_hold_s`` of every filter, s."""
    lag: float = 0.08
    """Horizontal lag T of plant and model, s."""
    seconds: float = 3.0
    """Length of the flight."""
    slow: int = 1
    """Vehicle 0 runs its filter (and hears the mesh) every ``slow`` ticks; the others every
    tick (with ``hold`` = slow ticks: a hold longer than the neighbours' ticks)."""


@dataclass(frozen=True)
class Outcome:
    closest: float
    """Closest centre distance of any pair, m."""
    fresh: float
    """Fraction of (filter call, neighbour) states called fresh."""
    excess: float
    """Largest envelope error beyond what the rows allow (<= 0: inside), m or m/s."""
    where: tuple
    """(t, receiver, neighbour, 'p' or 'v', error, allowed) of the largest excess."""


def _attack(s: SafetySettings, plant: _Plant, rng, k: int, target: np.ndarray) -> tuple:
    """-> (nominal commands, the disturbance for the coming tick as (n, 3) or None, target)."""
    n = len(plant.p)
    if k % 20 == 0:  # each chases another at full thrust, a new one now and then
        target = (np.arange(n) + rng.integers(1, n, n)) % n
    aim = plant.p[target] - plant.p
    aim /= np.maximum(np.linalg.norm(aim, axis=1, keepdims=True), 1e-9)
    nominal = _limited(4.0 * aim + rng.normal(0, 1.5, (n, 3)))  # a new command every tick
    if k % 25:
        return nominal, None, target
    # Horizontal, |d| = δ: towards the nearest neighbour, or a random direction.
    gap = plant.p[None] - plant.p[:, None]
    gap[..., 2] = 0.0
    dist = np.linalg.norm(gap, axis=-1) + np.eye(n) * 1e9
    push = gap[np.arange(n), dist.argmin(axis=1)]
    push = np.where(rng.random((n, 1)) < 0.5, push, rng.normal(0, 1, (n, 3)))
    push[:, 2] = 0.0
    push *= s.disturbance_m_s2 / np.maximum(np.linalg.norm(push, axis=1, keepdims=True), 1e-12)
    return nominal, push, target


def _envelope(s: SafetySettings, fleet, oracle: tuple, r: int, t: float) -> tuple:
    """(largest excess, where) over the states ``fleet`` calls fresh (see the module's doc)."""
    delta, theta, lag = s.disturbance_m_s2, s.actuation_delay_s, s.actuation_lag_s
    worst: tuple = (-np.inf, ())
    for j in np.flatnonzero(fleet.fresh):
        tau, c = fleet.ages[j], fleet.command[j]
        y = fleet.flat_position[j] + fleet.flat_velocity[j] * tau + 0.5 * c * tau**2
        y_dot = fleet.flat_velocity[j] + c * tau
        lag_v, lag_p = fleet.lag_error[j]
        drift = (lag + theta) * delta * tau  # the disturbance's drift of y against y'
        checks = (
            ("p", y - oracle[0][j], 0.5 * delta * tau**2 + drift + lag_p + lag_v * tau),
            ("v", y_dot - oracle[1][j], delta * tau + lag_v),
        )
        for kind, error, allowed in checks:
            e = float(np.linalg.norm(error))
            if e - allowed > worst[0]:
                worst = (e - allowed, (round(t, 3), r, int(j), kind, e, allowed))
    return worst


def _against_the_losses(nominal: np.ndarray, lost: np.ndarray, heard: list) -> np.ndarray:
    """A vehicle whose packet is lost to someone turns to full thrust against the command that
    receiver last heard from it: the receiver's model then holds the command furthest from the
    one flown, and the estimate's residual lag is as large as it gets."""
    out = nominal.copy()
    for j in np.flatnonzero(lost.any(axis=0)):
        c = heard[int(np.flatnonzero(lost[:, j])[0])][j][3]
        out[j] = _limited(-8.0 * c[None] / max(float(np.linalg.norm(c)), 1e-9))[0]
    return out


def _hear_and_filter(f: SafetyFilter, r: int, t: float, plant, sent, heard: list, nominal):
    """Receiver ``r``'s filter on what it heard (itself: now): -> (command (3,), snapshot)."""
    n = len(sent)
    state, ages = FleetState.zeros(n), np.zeros(n)
    for j in range(n):
        stamp, p, v, c = (t, plant.p[j], plant.v[j], sent[j]) if j == r else heard[j]
        state.position[j], state.velocity[j], state.acceleration[j, :3] = p, v, c
        ages[j] = t - stamp
    u, _ = f.filter(t, [r], state, ages, nominal[r : r + 1])
    return u[0], f.last_fleet


def _fly(d: Draw) -> Outcome:
    s = SafetySettings(command_hold_s=d.hold, actuation_lag_s=d.lag)
    n, rng = d.n, np.random.default_rng(d.seed)
    angles = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 0.5, n)
    radius = rng.uniform(0.35, 0.8)
    position = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), 2 + 0 * angles])
    plant = _Plant(position, rng.uniform(-0.5, 0.5, (n, 3)) * [1, 1, 0.2], s)
    oracle = ActuationModel(plant.lag, plant.delay)
    filters = [SafetyFilter(s, LIMITS, SAFETY_M) for _ in range(n)]
    period = np.array([d.slow] + [1] * (n - 1))
    sent = np.zeros((n, 3))
    # what receiver r last heard of each vehicle: stamp, position, velocity, command; before
    # the start every vehicle coasted with no command (a packet's command is what it sent)
    before = [(-DT, plant.p[j] - plant.v[j] * DT, plant.v[j].copy(), sent[j]) for j in range(n)]
    heard = [list(before) for _ in range(n)]
    closest, fresh, total, excess = np.inf, 0, 0, (-np.inf, ())
    push, target = np.zeros((n, 3)), (np.arange(n) + 1) % n
    for k in range(round(d.seconds / DT)):
        t = k * DT
        oracle.update(t, sent)
        truth = oracle.predicted_state(plant.p, plant.v)
        calling = np.flatnonzero(k % period == 0)
        lost = (rng.random((n, n)) < d.loss) & (k % period == 0)[:, None]  # this tick's packets
        np.fill_diagonal(lost, False)
        nominal, new_push, target = _attack(s, plant, rng, k, target)
        nominal = _against_the_losses(nominal, lost, heard)
        push = push if new_push is None else new_push
        out = sent.copy()
        for r in calling:
            u, fleet = _hear_and_filter(filters[r], int(r), t, plant, sent, heard[r], nominal)
            fresh += int(fleet.fresh.sum())
            total += n - 1
            excess = max(excess, _envelope(s, fleet, truth, int(r), t), key=lambda e: e[0])
            out[r] = u
        for r in calling:  # the packets r hears at its next tick
            for j in np.flatnonzero(~lost[r]):
                heard[r][j] = (t, plant.p[j].copy(), plant.v[j].copy(), out[j].copy())
        sent = out
        plant.run(t, out, push)
        dist = np.linalg.norm(plant.p[:, None] - plant.p[None], axis=-1)
        closest = min(closest, float(dist[np.triu_indices(n, 1)].min()))
    return Outcome(closest, fresh / max(total, 1), float(excess[0]), excess[1])


KEEP_OUT = SAFETY_M + SafetySettings().margin_m


def _holds(d: Draw) -> Outcome:
    """Fly ``d`` and assert both checks."""
    out = _fly(d)
    assert out.excess <= ENVELOPE_TOL, (d, out)
    assert out.closest >= KEEP_OUT - 0.01, (d, out)  # the 10 ms zero-order hold
    return out


QUICK = {
    "deadline": None,
    "suppress_health_check": [HealthCheck.too_slow],
    "phases": [Phase.explicit, Phase.generate],  # a seed shrinks to nothing simpler
    "report_multiple_bugs": False,
}
PROFILE = (
    settings(max_examples=EXAMPLES, **QUICK)
    if EXAMPLES
    else settings(max_examples=6, derandomize=True, **QUICK)
)


@PROFILE
@given(
    st.integers(2, 4),
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.0, 0.1, 0.3]),
    st.sampled_from([0.0, 0.08]),
)
def test_adversarial_fleets_on_a_lossy_mesh_keep_the_envelope_and_the_distance(n, seed, loss, lag):
    out = _holds(Draw(n, seed, loss, lag=lag))
    if loss == 0.0:
        assert out.fresh > 0.8, out  # the relaxation was in force, not skipped


@pytest.mark.parametrize(("loss", "lag"), [(0.1, 0.08), (0.1, 0.0), (0.3, 0.0)])
def test_fixed_draws_through_the_paths_after_a_loss(loss, lag):
    """4 vehicles, seed 0: at 10 % loss and T = 0.08 states turn fresh again while the estimate
    still carries a lost command's trace (the lag term is up to 3x δ τ); at T = 0 a state turns
    fresh as soon as the lost command has left the dead time (only ``clean`` keeps it stale
    before). Each of the three mutants in docs/safety.md fails one of these."""
    _holds(Draw(4, 0, loss, lag=lag))


def test_a_hold_longer_than_the_neighbours_ticks_breaks_the_envelope():
    """The check can fail: vehicle 0 ticks every 3 periods and claims its own period as the
    hold (``command_hold_s`` = 3 ticks) while its neighbours change commands every tick. Its
    one-period-old states are called fresh and fall outside the envelope; with the hold of the
    neighbours' tick (the right one) nothing is fresh for it and the envelope holds."""
    wrong = _fly(Draw(3, 2, 0.0, hold=3 * DT, seconds=1.0, slow=3))
    assert wrong.excess > 1e-3, wrong  # m or m/s: far beyond the integration's error
    right = _fly(Draw(3, 2, 0.0, hold=DT, seconds=1.0, slow=3))
    assert right.excess <= ENVELOPE_TOL, right


def test_the_relaxation_is_in_force_on_a_clean_mesh_and_gone_under_loss():
    """Fresh states are what the hold buys; a lost packet falls back to the worst case, and the
    estimate's residual lag keeps a vehicle out of it for a while after."""
    clean = _fly(Draw(3, 1, 0.0, seconds=1.0)).fresh
    lossy = _fly(Draw(3, 1, 0.3, seconds=1.0)).fresh
    none = _fly(Draw(3, 1, 0.0, hold=0.0, seconds=1.0)).fresh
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
