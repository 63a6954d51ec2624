"""SGASMC and the baselines on a double integrator with a bounded disturbance.

The closed loop the laws see is sigma' = u + delta (control-math note), so a scalar double
integrator x'' = a + delta(t) with a = x''_d + lambda e' - u is the exact test bed.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config.schema import AsmcGains, ControllerSection, PidGains, SgasmcGains
from companion.control.sliding import Asmc, PidOnSurface, Sgasmc, make_law, signed_sqrt

DT = 0.01
LAM = 3.0


def _fly(law, disturbance, t_end, x0=1.0):
    """Regulate x to 0; return time series of sigma and the gain."""
    x, v = x0, 0.0
    sig, gains = [], []
    for k in range(int(t_end / DT)):
        t = k * DT
        e, e_dot = -x, -v
        sigma = np.array([[e_dot + LAM * e]])
        u = law.output(sigma)
        a = float(LAM * e_dot - u[0, 0])
        law.update(sigma, DT, np.zeros((1, 1), dtype=bool))
        v += DT * (a + disturbance(t))
        x += DT * v
        sig.append(abs(sigma[0, 0]))
        gains.append(float(law.gains[0, 0]))
    return np.array(sig), np.array(gains)


def ultimate_bound(disturbance: float, gains: SgasmcGains | None = None) -> float:
    """|sigma| where the law at its adapted gain just matches the disturbance.

    K' = 0 gives K^2 = sqrt(alpha / beta) |sigma|^1/2; the practical finite-time neighbourhood is
    where 2 K |sigma|^1/2 + K^2 |sigma| / 2 = disturbance (monotone in |sigma|, so bisect).
    """
    gains = gains or SgasmcGains()
    ratio = np.sqrt(gains.alpha / gains.beta)
    lo, hi = 0.0, 100.0
    for _ in range(100):
        s = 0.5 * (lo + hi)
        k = np.sqrt(ratio * np.sqrt(s))
        lo, hi = (s, hi) if 2 * k * np.sqrt(s) + 0.5 * k * k * s < disturbance else (lo, s)
    return hi


def test_sgasmc_reaches_a_neighbourhood_of_zero_in_finite_time_under_disturbance():
    law = Sgasmc(SgasmcGains(alpha=4.0, beta=0.125), (1, 1))
    bound = ultimate_bound(1.1)
    sig, gains = _fly(law, lambda t: 0.8 * np.sin(2.0 * t) + 0.3, 30.0, x0=3.0)
    reached = np.flatnonzero(sig < 1.5 * bound)
    assert len(reached) and reached[0] * DT < 5.0  # finite-time reaching
    assert sig[int(10 / DT) :].max() < 1.5 * bound  # and it stays in the neighbourhood
    assert sig[0] > 5 * bound  # (the test starts far outside it)
    assert gains.min() >= 0.0


def test_sgasmc_gain_falls_back_when_the_disturbance_goes_away():
    law = Sgasmc(SgasmcGains(alpha=4.0, beta=0.125), (1, 1))
    sig, gains = _fly(law, lambda t: 2.0 * np.sign(np.sin(3.0 * t)) if t < 20.0 else 0.0, 60.0)
    during = gains[int(10 / DT) : int(20 / DT)].mean()
    after = gains[int(50 / DT) :].mean()
    assert after < 0.6 * during  # no overestimation: the gain comes back down
    assert sig[int(50 / DT) :].max() < 0.02


@settings(max_examples=60, deadline=None)
@given(st.floats(-5, 5), st.floats(0.0, 1.0), st.floats(0.5, 3.0))
def test_sgasmc_settles_for_any_start_and_bounded_disturbance(x0, amp, freq):
    law = Sgasmc(SgasmcGains(), (1, 1))
    sig, gains = _fly(law, lambda t: amp * np.sin(freq * t), 25.0, x0=x0)
    assert sig[int(20 / DT) :].max() < 1.5 * ultimate_bound(amp) + 1e-3
    assert np.isfinite(gains).all() and (gains >= 0).all()


def test_sgasmc_law_matches_the_paper_equations():
    law = Sgasmc(SgasmcGains(alpha=4.0, beta=0.125, k0=1.5), (1, 2))
    sigma = np.array([[0.49, -4.0]])
    np.testing.assert_allclose(
        law.output(sigma), [[-2 * 1.5 * 0.7 - 1.125 * 0.49, 2 * 1.5 * 2.0 + 1.125 * 4.0]]
    )
    law.update(sigma, 0.1, np.array([[False, True]]))
    k_dot = 2.0 * 0.7 - np.sqrt(0.125) * 1.5**2
    np.testing.assert_allclose(law.gains, [[1.5 + 0.1 * k_dot, 1.5]])  # growth frozen


def test_a_saturated_gain_may_shrink_but_not_grow():
    law = Sgasmc(SgasmcGains(alpha=4.0, beta=0.125, k0=4.0), (1, 2))
    law.update(np.array([[0.0, 100.0]]), 0.1, np.array([[True, True]]))
    assert law.gains[0, 0] < 4.0  # decay continues (no locked-in gain)
    assert law.gains[0, 1] == 4.0  # growth blocked
    asmc = Asmc(AsmcGains(k0=2.0), (1, 2))
    asmc.update(np.array([[0.0, 5.0]]), 0.1, np.array([[True, True]]))
    assert asmc.gains[0, 0] == 2.0  # |sigma| < eps: would shrink, but by 0 here
    assert asmc.gains[0, 1] == 2.0
    pid = PidOnSurface(PidGains(ki=1.0), (1, 1))
    pid.update(np.array([[1.0]]), 0.1, np.array([[False]]))
    pid.update(np.array([[1.0]]), 0.1, np.array([[True]]))  # winding further: refused
    before = pid.output(np.zeros((1, 1)))
    pid.update(np.array([[-1.0]]), 0.1, np.array([[True]]))  # unwinding: taken
    assert abs(pid.output(np.zeros((1, 1)))[0, 0]) < abs(before[0, 0])


def test_gain_never_goes_negative():
    law = Sgasmc(SgasmcGains(alpha=4.0, beta=100.0, k0=1.0), (1, 1))
    law.update(np.zeros((1, 1)), 1.0, np.zeros((1, 1), dtype=bool))
    assert law.gains[0, 0] == 0.0


def test_signed_sqrt_is_continuous_and_odd():
    x = np.linspace(-1e-6, 1e-6, 11)
    y = signed_sqrt(x)
    assert y[5] == 0.0 and (np.diff(y) > 0).all()
    np.testing.assert_allclose(signed_sqrt(-x), -y)


@pytest.mark.parametrize(
    "law",
    [lambda: Asmc(AsmcGains(), (1, 1)), lambda: PidOnSurface(PidGains(kp=3.0, ki=2.0), (1, 1))],
    ids=["asmc", "pid"],
)
def test_baselines_regulate_the_same_plant(law):
    sig, _ = _fly(law(), lambda t: 0.3 * np.sin(2.0 * t), 30.0)
    assert sig[int(20 / DT) :].max() < 0.3


def test_asmc_gain_adapts_up_and_down():
    law = Asmc(AsmcGains(adaptation_rate=4.0, epsilon=0.05, k_min=0.1, k0=0.1), (1, 1))
    law.update(np.array([[1.0]]), 0.1, np.zeros((1, 1), dtype=bool))
    assert law.gains[0, 0] == pytest.approx(0.5)
    law.update(np.array([[0.01]]), 0.1, np.zeros((1, 1), dtype=bool))
    assert law.gains[0, 0] < 0.5


def test_make_law_dispatches_on_kind():
    from companion.config import ControllerKind

    sec = ControllerSection()
    assert isinstance(make_law(sec, 3), Sgasmc)
    assert isinstance(make_law(sec, 3, ControllerKind.ASMC), Asmc)
    assert isinstance(make_law(sec, 3, ControllerKind.PID), PidOnSurface)
    assert make_law(sec, 3).gains.shape == (3, 4)
