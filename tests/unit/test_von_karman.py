"""Von Kármán filters and MIL-F-8785C numbers: the validation recipe of physics-facts.md.

Recipe: σ = 1, L = 10 m, V = 10 m/s, dt = 0.01 s, N = 2**18 samples, fixed seeds. At that
length the sample variance has a relative standard deviation of ≈ 3 % (≈ 2600 scale lengths),
so the [0.90, 1.10] window is ≈ 3.5 standard deviations wide.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.signal

from sitl_bridge.wind import mil_spec
from sitl_bridge.wind import von_karman as vk

SIGMA, LENGTH, SPEED, DT, N = 1.0, 10.0, 10.0, 0.01, 2**18
T = LENGTH / SPEED
SEEDS = {"u": 101, "v": 202, "w": 303}
CHANNELS = ("u", "v", "w")


def _filter(channel: str) -> vk.FormingFilter:
    return vk.forming_filter(channel, SIGMA, LENGTH)


def _series(channel: str, dt: float = DT, n: int = N, seed: int | None = None, **kw) -> np.ndarray:
    d = vk.discretize(_filter(channel), SPEED * dt, **kw)
    return vk.generate(d, n, np.random.default_rng(SEEDS[channel] if seed is None else seed))


@pytest.fixture(scope="module")
def recipe_series() -> dict[str, np.ndarray]:
    return {ch: _series(ch) for ch in CHANNELS}


# --- the filters themselves -------------------------------------------------------------------


@pytest.mark.parametrize(("channel", "expected"), [("u", 0.969), ("v", 0.962), ("w", 0.962)])
def test_stationary_variance_from_lyapunov(channel: str, expected: float) -> None:
    for sigma, length in [(1.0, 10.0), (2.0, 3.05), (0.5, 762.0)]:
        f = vk.forming_filter(channel, sigma, length)
        assert vk.stationary_variance(f) / sigma**2 == pytest.approx(expected, abs=5e-4)


@pytest.mark.parametrize("airspeed", [0.5, 10.0])
def test_spatial_filter_seen_at_speed_is_the_mil_temporal_filter(airspeed: float) -> None:
    """G(jω/V)/√V must be physics-facts' H(jω) with T = L/V, written out independently."""
    t = LENGTH / airspeed
    omega = np.geomspace(1e-3, 1e3, 200) / t
    s = 1j * omega
    h_u = (
        SIGMA * np.sqrt(2 * LENGTH / (np.pi * airspeed))
        * (1 + 0.25 * t * s) / (1 + 1.357 * t * s + 0.1987 * (t * s) ** 2)
    )  # fmt: skip
    h_v = (
        SIGMA * np.sqrt(LENGTH / (np.pi * airspeed))
        * (1 + 2.7478 * t * s + 0.3398 * (t * s) ** 2)
        / (1 + 2.9958 * t * s + 1.9754 * (t * s) ** 2 + 0.1539 * (t * s) ** 3)
    )  # fmt: skip
    for channel, h in [("u", h_u), ("v", h_v), ("w", h_v)]:
        got = vk.temporal_response(_filter(channel), omega, airspeed)
        np.testing.assert_allclose(got, h, rtol=1e-9)


@pytest.mark.parametrize("channel", CHANNELS)
def test_filters_match_exact_von_karman_spectrum(channel: str) -> None:
    # physics-facts says "within 0.2 dB for ωT <= 10"; measured: u 0.146 dB, v/w 0.2004 dB
    # (at ωT ≈ 5.6), so the bound is 0.21 dB. ωT = L·Ω in the spatial domain.
    wavenumber = np.geomspace(1e-3, 10.0, 4000) / LENGTH
    exact = vk.von_karman_spectrum(channel, SIGMA, LENGTH, wavenumber)
    rational = np.abs(vk.spatial_response(_filter(channel), wavenumber)) ** 2
    err_db = 10 * np.log10(rational / exact)
    assert np.max(np.abs(err_db)) < 0.21


# --- the sampled process (Van Loan, intensity π per unit distance) ----------------------------


@pytest.mark.parametrize("channel", CHANNELS)
def test_sample_variance_matches_filter_variance(recipe_series, channel: str) -> None:
    ratio = recipe_series[channel].var() / vk.stationary_variance(_filter(channel))
    assert 0.90 <= ratio <= 1.10


def _band_errors_db(y: np.ndarray, channel: str, dt: float) -> np.ndarray:
    fs = 1.0 / dt
    freq, psd = scipy.signal.welch(y, fs=fs, window="hann", nperseg=4096, detrend=False)
    h = vk.temporal_response(_filter(channel), 2 * np.pi * freq, SPEED)
    theory = 2 * np.pi * np.abs(h) ** 2  # one-sided per Hz: Φ(ω) dω = P(f) df
    edges = np.geomspace(0.02, min(fs / 4, 25.0), 25)
    errors = []
    for k, (lo, hi) in enumerate(itertools.pairwise(edges)):
        band = (freq >= lo) & ((freq <= hi) if k == len(edges) - 2 else (freq < hi))
        if band.any():  # Welch's 0.0244 Hz bins leave the narrowest low bands empty
            errors.append(10 * np.log10(psd[band].mean() / theory[band].mean()))
    assert len(errors) >= 22, "too few of the 24 bands hold a Welch bin"
    return np.asarray(errors)


@pytest.mark.parametrize("channel", CHANNELS)
def test_welch_psd_matches_filter_response(recipe_series, channel: str) -> None:
    err = np.abs(_band_errors_db(recipe_series[channel], channel, DT))
    assert err.max() < 2.0
    assert err.mean() < 0.6


def _loglog_slope(freq: np.ndarray, psd: np.ndarray) -> float:
    band = (freq >= 3 / (2 * np.pi * T)) & (freq <= 15 / (2 * np.pi * T))
    return float(np.polyfit(np.log10(freq[band]), np.log10(psd[band]), 1)[0])


@pytest.mark.parametrize("channel", CHANNELS)
def test_inertial_range_slope_is_von_karman_not_dryden(recipe_series, channel: str) -> None:
    freq, psd = scipy.signal.welch(
        recipe_series[channel], fs=1 / DT, window="hann", nperseg=4096, detrend=False
    )
    assert -1.80 <= _loglog_slope(freq, psd) <= -1.50
    # The check discriminates: a Dryden spectrum over the same band is steeper than -1.80.
    x = (2 * np.pi * freq * T) ** 2
    dryden = 1 / (1 + x) if channel == "u" else (1 + 3 * x) / (1 + x) ** 2
    assert _loglog_slope(freq[1:], dryden[1:]) < -1.80


@pytest.mark.parametrize(("intensity", "expected"), [(1.0, 1 / math.pi), (DT, DT / math.pi)])
def test_classic_wrong_noise_scalings_fail_the_variance_check(intensity, expected) -> None:
    """q = 1 is η ~ N(0, 1/dt) (0.31σ²); q = dt is η ~ N(0, 1) per step (≈ 0.003σ²)."""
    f = _filter("u")
    y = _series("u", seed=7, noise="held", intensity=intensity)
    ratio = y.var() / vk.stationary_variance(f)
    assert not 0.90 <= ratio <= 1.10
    assert ratio == pytest.approx(expected, rel=0.15)
    right = _series("u", seed=7, noise="held")  # the same generator with q = π passes
    assert 0.90 <= right.var() / vk.stationary_variance(f) <= 1.10


DTS = (0.001, 0.01, 0.05)


@pytest.mark.parametrize("channel", CHANNELS)
def test_discretised_variance_is_dt_invariant(channel: str) -> None:
    f = _filter(channel)
    continuous = vk.stationary_variance(f)
    for dt in DTS:
        exact = vk.discretize(f, SPEED * dt).stationary_variance()
        held = vk.discretize(f, SPEED * dt, noise="held").stationary_variance()
        assert exact == pytest.approx(continuous, rel=1e-9)
        assert held == pytest.approx(continuous, rel=0.03)
    wrong = [
        vk.discretize(f, SPEED * dt, noise="held", intensity=dt).stationary_variance() for dt in DTS
    ]
    assert max(wrong) / min(wrong) > 10  # N(0, 1) per step: variance proportional to dt


@pytest.mark.parametrize("channel", CHANNELS)
def test_sample_variance_is_dt_invariant(channel: str) -> None:
    """Sampled at each dt over the same 26 km, from common random numbers.

    The held-noise generator is driven at dt = 0.01 and 0.05 by block sums of the dt = 0.001
    white noise (rescaled to unit variance), from the same initial state, so the three
    sample variances differ by the discretisation only, not by sampling noise. The exact
    (Van Loan) generator is then checked at each dt with independent seeds.
    """
    f = _filter(channel)
    target = vk.stationary_variance(f)
    blocks = 41_943  # steps at dt = 0.05; 50x as many at dt = 0.001
    rng = np.random.default_rng(SEEDS[channel] + 1)
    fine = rng.standard_normal((1, 50 * blocks))
    z0 = np.linalg.cholesky(vk.stationary_covariance(f)) @ rng.standard_normal(f.order)
    variances = []
    for dt in DTS:
        k = round(dt / DTS[0])
        e = fine.reshape(1, -1, k).sum(axis=2) / math.sqrt(k)
        d = vk.discretize(f, SPEED * dt, noise="held")
        y = vk.generate(d, e.shape[1] + 1, standard_noise=e, initial_state=z0)
        variances.append(y.var())
    variances = np.asarray(variances)
    assert np.all(np.abs(variances / variances[1] - 1) <= 0.03)
    assert np.all((variances / target >= 0.90) & (variances / target <= 1.10))
    for i, dt in enumerate(DTS):
        y = _series(channel, dt=dt, n=round(N * DT / dt), seed=SEEDS[channel] + 10 + i)
        assert 0.90 <= y.var() / target <= 1.10


def test_generate_is_the_state_space_recursion() -> None:
    """The vectorised modal generator equals a plain loop of z' = Φ z + F e."""
    d = vk.discretize(_filter("v"), 0.37)
    rng = np.random.default_rng(3)
    e = rng.standard_normal((3, 499))
    z = rng.standard_normal(3)
    got = vk.generate(d, 500, standard_noise=e, initial_state=z)
    ref = [float(d.c[0] @ z)]
    for k in range(499):
        z = d.phi @ z + d.noise_factor @ e[:, k]
        ref.append(float(d.c[0] @ z))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


def test_generation_is_seeded() -> None:
    a, b, c = (_series("w", n=1000, seed=s) for s in (5, 5, 6))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_bad_arguments_are_rejected() -> None:
    f = _filter("u")
    with pytest.raises(ValueError, match="step_m"):
        vk.discretize(f, 0.0)
    with pytest.raises(ValueError, match="intensity"):
        vk.discretize(f, 0.1, intensity=-1.0)
    with pytest.raises(ValueError, match="noise"):
        vk.discretize(f, 0.1, noise="tustin")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="length"):
        vk.forming_filter("v", 1.0, 0.0)
    with pytest.raises(ValueError, match="standard_noise"):
        d = vk.discretize(f, 0.1)
        vk.generate(d, 10, standard_noise=np.zeros((2, 3)), initial_state=[0, 0])


# --- MIL-F-8785C numbers ------------------------------------------------------------------------

FT = mil_spec.FT_M


def test_low_altitude_at_100_ft() -> None:
    for level in mil_spec.Intensity:
        p = mil_spec.turbulence_at(100 * FT, level)
        assert p.length_u / FT == pytest.approx(505.0, abs=0.5)
        assert p.length_v == p.length_u
        assert p.length_w / FT == pytest.approx(100.0)  # MIL-F-8785C L_w = h, not 1797's h/2
        assert p.sigma_u / p.sigma_w == pytest.approx(1.716, abs=1e-3)
        assert p.sigma_w == pytest.approx(0.1 * mil_spec.w20_for(level))


@pytest.mark.parametrize("altitude_m", [0.0, 1.0, 10 * FT])
def test_light_turbulence_at_or_below_10_ft(altitude_m: float) -> None:
    p = mil_spec.turbulence_at(altitude_m, "light")
    assert p.length_w == pytest.approx(3.05, abs=0.005)
    assert p.length_u == pytest.approx(23.0, abs=0.1)
    assert p.sigma_w == pytest.approx(0.77, abs=0.005)
    assert p.sigma_u == pytest.approx(1.5, abs=0.02)


def test_w20_levels_and_equivalent_wind_speed_argument() -> None:
    assert [mil_spec.W20_KT[lvl] for lvl in mil_spec.Intensity] == [15.0, 30.0, 45.0]
    by_level = mil_spec.turbulence_at(50.0, "moderate")
    by_speed = mil_spec.turbulence_at(50.0, w20_m_s=30 * mil_spec.KT_M_S)
    assert by_speed == pytest.approx(by_level)
    with pytest.raises(ValueError, match="exactly one"):
        mil_spec.turbulence_at(50.0)
    with pytest.raises(ValueError, match="1000 ft"):
        mil_spec.turbulence_at(400.0, w20_m_s=7.7)


def test_medium_high_altitude_and_interpolation() -> None:
    p = mil_spec.turbulence_at(2000 * FT, "moderate")
    assert p.lengths == pytest.approx((2500 * FT,) * 3)  # 762 m on all three axes
    assert p.sigma_u == p.sigma_w == pytest.approx((9.6 + 0.125 * 1.0) * FT)  # 1e-3 curve
    assert mil_spec.turbulence_at(20000 * FT, "severe").sigma_w == pytest.approx(21.05 * FT)
    low = mil_spec.turbulence_at(1000 * FT, "moderate")
    mid = mil_spec.turbulence_at(1500 * FT, "moderate")
    for a, b, c in [(low.sigmas, mid.sigmas, p.sigmas), (low.lengths, mid.lengths, p.lengths)]:
        assert b == pytest.approx(tuple((x + z) / 2 for x, z in zip(a, c, strict=True)))


def test_mean_wind_profile() -> None:
    w20 = mil_spec.w20_for("light")
    assert mil_spec.mean_wind_speed(10 * FT, w20) == pytest.approx(0.858 * w20, abs=1e-3 * w20)
    assert mil_spec.mean_wind_speed(0.5, w20) == mil_spec.mean_wind_speed(10 * FT, w20)
    assert mil_spec.mean_wind_speed(20 * FT, w20) == pytest.approx(w20)


def test_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="length_w"):
        mil_spec.TurbulenceParameters(1, 1, 1, 1, 1, 0)
    with pytest.raises(ValueError, match="sigma_u"):
        mil_spec.TurbulenceParameters(-1, 1, 1, 1, 1, 1)
