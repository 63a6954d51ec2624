"""The fleet's wind field: timing, seeding, geometry and statistics of what vehicles see.

Scenario: light MIL-F-8785C turbulence at 3 m (clipped to 10 ft: L_w = 3.05 m, L_u = 23 m,
σ_w = 0.77 m/s, σ_u = 1.51 m/s) in the profile's mean wind there (0.86 W20 = 6.6 m/s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.wind import von_karman as vk
from sitl_bridge.wind.field import CalmAir, VonKarmanWind, WindField
from sitl_bridge.wind.mil_spec import mean_wind_speed, turbulence_at, w20_for

TURB = turbulence_at(3.0, "light")
W = mean_wind_speed(3.0, w20_for("light"))


def _wind(**kw) -> VonKarmanWind:
    args: dict = dict(
        n_vehicles=1, turbulence=TURB, mean_speed_m_s=W, mean_from_deg=0.0,
        start_s=0.0, duration_s=60.0,
    )  # fmt: skip
    args.update(kw)
    return VonKarmanWind(**args)


def _record(wind: VonKarmanWind, positions, times, velocities=None) -> np.ndarray:
    """(len(times), N, 3) gust components (u, v, w) seen at fixed positions."""
    p = np.asarray(positions, dtype=float)
    v = np.zeros_like(p) if velocities is None else np.asarray(velocities, dtype=float)
    return np.array([wind.gust_components(t, p, v) for t in times])


def test_both_fields_follow_the_protocol() -> None:
    assert isinstance(CalmAir(), WindField)
    assert isinstance(_wind(), WindField)
    np.testing.assert_array_equal(CalmAir().sample(0.0, np.ones((4, 3)), np.ones((4, 3))), 0.0)


def test_off_before_start_then_on_and_ramped() -> None:
    p, v = np.zeros((1, 3)), np.zeros((1, 3))
    step = _wind(start_s=5.0, duration_s=20.0)
    ramped = _wind(start_s=5.0, ramp_s=2.0, duration_s=20.0)
    for t in (0.0, 4.999):
        np.testing.assert_array_equal(step.sample(t, p, v), 0.0)
        np.testing.assert_array_equal(ramped.sample(t, p, v), 0.0)
    assert np.linalg.norm(step.sample(5.0, p, v)) > 1.0  # mean wind 6.6 m/s plus gusts
    np.testing.assert_allclose(ramped.sample(6.0, p, v), 0.5 * step.sample(6.0, p, v))
    np.testing.assert_allclose(ramped.sample(7.5, p, v), step.sample(7.5, p, v))


def test_mean_wind_direction_is_meteorological() -> None:
    from_north = _wind(mean_from_deg=0.0)
    np.testing.assert_allclose(from_north.mean_velocity, [0.0, -W, 0.0], atol=1e-12)
    np.testing.assert_allclose(_wind(mean_from_deg=90.0).mean_velocity, [-W, 0, 0], atol=1e-12)
    from_sw = _wind(mean_from_deg=225.0).mean_velocity
    np.testing.assert_allclose(from_sw, W * np.array([1, 1, 0]) / math.sqrt(2), atol=1e-12)
    along, lateral, up = from_north.axes
    np.testing.assert_allclose(np.cross(up, along), lateral)  # v = up × along
    # The long-run average of the sampled wind is the mean wind.
    times = np.arange(0.0, 59.0, 0.05)
    winds = np.array([from_north.sample(t, np.zeros((1, 3)), np.zeros((1, 3)))[0] for t in times])
    assert winds[:, 1].mean() == pytest.approx(-W, abs=1.0)
    assert abs(winds[:, 0].mean()) < 1.0


def test_gust_components_reconstruct_the_wind() -> None:
    wind = _wind(n_vehicles=3, mean_from_deg=60.0, ramp_s=10.0)
    p = np.array([[0.0, 0, 3], [5, -3, 3], [-20, 10, 4]])
    for t in (2.0, 30.0):
        g = wind.gust_components(t, p, np.zeros_like(p))
        rebuilt = wind.ramp(t) * wind.mean_velocity + g @ wind.axes
        np.testing.assert_allclose(rebuilt, wind.sample(t, p, np.zeros_like(p)), atol=1e-12)


def test_reproducible_with_seed_and_different_with_another() -> None:
    p = np.array([[1.0, 2.0, 3.0]])
    times = np.linspace(0.0, 50.0, 200)
    a, b, c = (_record(_wind(seed=s), p, times) for s in (4, 4, 5))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_shared_field_is_advected_by_the_mean_wind() -> None:
    """Taylor: what a hovering vehicle sees τ later, one W τ upwind saw now."""
    wind = _wind(n_vehicles=2, mean_from_deg=30.0)
    toward = wind.mean_velocity / W
    here = np.array([[2.0, -1.0, 3.0], [0.0, 0.0, 3.0]])
    upwind = here - toward * W * 1.5
    np.testing.assert_allclose(
        wind.sample(11.5, here, np.zeros((2, 3))), wind.sample(10.0, upwind, np.zeros((2, 3)))
    )


@pytest.fixture(scope="module")
def hover_pair_records() -> tuple[np.ndarray, float]:
    """Three hovering vehicles: at 0, 0.1 m and 100 m downwind; 3000 s at 10 Hz."""
    wind = _wind(n_vehicles=3, duration_s=3000.0, extent_m=150.0, seed=11)
    toward = wind.mean_velocity / W
    p = np.array([[0.0, 0.0, 3.0]] * 3) + np.outer([0.0, 0.1, 100.0], toward)
    rec = _record(wind, p, np.arange(0.0, 3000.0, 0.1))
    assert wind.out_of_range_samples == 0
    return rec, wind.grid_step_m


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def _interpolated_correlation(f: vk.FormingFilter, lag_m: float, grid_m: float) -> float:
    """Expected correlation at lag_m of the field as sampled: linear interpolation between
    grid nodes smooths it (raising short-lag correlation), averaged over the grid phase."""
    a = (np.arange(512) + 0.5) / 512  # phase of the first point within its grid cell
    x2 = (a * grid_m + lag_m) / grid_m
    i2 = np.floor(x2)
    b = x2 - i2
    rho = lambda k: vk.autocorrelation(f, k * grid_m)  # noqa: E731 (lag in grid cells)
    cov = sum(
        wp * wq * rho(i2 + q - p)
        for p, wp in ((0, 1 - a), (1, a))
        for q, wq in ((0, 1 - b), (1, b))
    )
    var = (1 - a) ** 2 + a**2 + 2 * a * (1 - a) * rho(np.array([1.0]))[0]
    return float(cov.mean() / var.mean())


def test_nearby_vehicles_see_correlated_gusts(hover_pair_records) -> None:
    rec, grid_m = hover_pair_records
    for c, f in enumerate(vk.filters_for(TURB)):
        rho = _corr(rec[:, 0, c], rec[:, 1, c])
        assert rho == pytest.approx(_interpolated_correlation(f, 0.1, grid_m), abs=0.01)
        if c < 2:  # u, v (L = 23 m): nearly identical. w (L = 3.05 m): ρ(0.1 m) ≈ 0.93-0.95.
            assert rho > 0.95


def test_far_apart_vehicles_decorrelate(hover_pair_records) -> None:
    # ρ(100 m) < 0.03 on every axis; over 20 km of field the estimate's sd is ≲ 0.035.
    rec, _ = hover_pair_records
    for c in range(3):
        assert abs(_corr(rec[:, 0, c], rec[:, 2, c])) < 0.15


def _variance_tolerance(f: vk.FormingFilter, spacing_m: float, n: int, grid_m: float):
    """Expected sample variance and its sd for n samples spacing_m apart.

    Linear interpolation between grid nodes lowers the variance on average to
    σ_f² (2/3 + ρ(h)/3); for a Gaussian process Var(s²) ≈ (2σ⁴/n) Σ_k (1 − |k|/n) ρ(k δ)².
    """
    var = vk.stationary_variance(f) * (2 / 3 + vk.autocorrelation(f, grid_m)[0] / 3)
    lags = np.arange(1, n)
    rho = vk.autocorrelation(f, lags * spacing_m)
    s = 1 + 2 * np.sum((1 - lags / n) * rho**2)
    return var, var * math.sqrt(2 * s / n)


def test_hovering_vehicle_sees_the_mil_variance() -> None:
    """A quad hovering in the mean wind sees σ² (times the filter's 0.97/0.96 and the
    interpolation factor) within 4 standard deviations of the estimator."""
    dt, n = 0.2, 30_000
    wind = _wind(duration_s=n * dt, seed=21)
    rec = _record(wind, [[0.0, 0.0, 3.0]], np.arange(n) * dt)[:, 0, :]
    for c, f in enumerate(vk.filters_for(TURB)):
        expected, sd = _variance_tolerance(f, W * dt, n, wind.grid_step_m)
        assert sd / expected < 0.04  # the test is sharp: under 4 % relative sd on every axis
        assert rec[:, c].var() == pytest.approx(expected, abs=4 * sd)
        assert 0.85 < rec[:, c].var() / f.sigma**2 < 1.05


def test_per_vehicle_fields_are_independent() -> None:
    dt, n = 0.2, 15_000
    wind = _wind(n_vehicles=2, shared=False, duration_s=n * dt, seed=3)
    rec = _record(wind, np.zeros((2, 3)), np.arange(n) * dt)  # both hover at the same spot
    for c, f in enumerate(vk.filters_for(TURB)):
        # Independent: sd of the estimate ≈ sqrt(Σρ²/n) ≤ 0.04 here, so 0.15 is ~4 sd.
        assert abs(_corr(rec[:, 0, c], rec[:, 1, c])) < 0.15
        for i in range(2):
            assert 0.8 < rec[:, i, c].var() / vk.stationary_variance(f) < 1.2
    assert wind.out_of_range_samples == 0


def test_per_vehicle_field_advances_with_air_relative_distance() -> None:
    """Drifting with the mean wind, a vehicle moves with the frozen air: its gust is constant."""
    wind = _wind(n_vehicles=2, shared=False, duration_s=20.0)
    v = np.array([wind.mean_velocity, [0.0, 0.0, 0.0]])
    rec = _record(wind, np.zeros((2, 3)), np.arange(0.0, 10.0, 0.05), velocities=v)
    assert np.ptp(rec[:, 0, :], axis=0).max() == 0.0
    assert np.ptp(rec[:, 1, :], axis=0).min() > 0.1
    with pytest.raises(ValueError, match="backwards"):
        wind.sample(5.0, np.zeros((2, 3)), v)


def test_out_of_range_samples_are_clipped_and_counted() -> None:
    wind = _wind(n_vehicles=2, extent_m=10.0)
    p = np.array([[0.0, 0.0, 3.0], [0.0, -500.0, 3.0]])  # 500 m downwind of the grid's end
    out = wind.sample(1.0, p, np.zeros((2, 3)))
    assert np.all(np.isfinite(out))
    assert wind.out_of_range_samples == 1
    p[0, 0] = math.nan
    with pytest.raises(ValueError, match="finite"):
        wind.sample(1.0, p, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="shape"):
        wind.sample(1.0, np.zeros((3, 3)), np.zeros((3, 3)))


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("n_vehicles", 0), ("n_vehicles", 2.5), ("n_vehicles", True),
        ("turbulence", "light"),
        ("mean_speed_m_s", -1.0), ("mean_speed_m_s", math.nan),
        ("mean_from_deg", math.inf),
        ("start_s", -1.0), ("ramp_s", -0.5), ("shared", 1), ("seed", -3),
        ("duration_s", 0.0), ("extent_m", 0.0),
        ("grid_step_m", 0.0), ("grid_step_m", 2.0),  # L_w/4 = 0.76 m
    ],
)  # fmt: skip
def test_bad_arguments_raise_naming_the_argument(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=name):
        _wind(**{name: value})


def test_oversized_grid_is_refused() -> None:
    with pytest.raises(ValueError, match="grid points"):
        _wind(n_vehicles=64, shared=False, duration_s=36_000.0)
