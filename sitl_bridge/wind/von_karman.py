"""Von Kármán forming filters in the spatial domain, discretised exactly.

Why the spatial domain: in frozen turbulence a gust is a function of the distance x travelled
through the air, so the MIL filters' ``T s = (L/V) s`` becomes ``L s_x`` (s_x conjugate to x).
Airspeed drops out: the filter stays regular at V = 0 and one discretisation serves any speed.

Scaling. Spatial white noise of two-sided intensity q per unit distance,
``E[ξ(x) ξ(x')] = q δ(x - x')``, through ``G(s_x)`` has the one-sided spatial spectrum
``(q/π) |G(jΩ)|²``. The spatial filter is ``G(s_x) = √V · H(V s_x)`` (H the MathWorks temporal
filter), so with q = π the process seen at speed V, u(t) = u_x(V t), has the one-sided temporal
spectrum ``|G(jω/V)|² / V = |H(jω)|²``: exactly MIL-F-8785C's ``2σ²L/(πV) / …``. A step of dt
in time is a step of Δ = V dt in distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np
import scipy.linalg
from numba import njit
from numpy.typing import NDArray

from sitl_bridge.jit import JIT
from sitl_bridge.wind.mil_spec import TurbulenceParameters

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

DEFAULT_INTENSITY = math.pi
"""Two-sided white-noise intensity the MIL filters are normalised for."""

# Polynomials in ζ = L s_x, highest power first (MathWorks' continuous Von Kármán block).
_LONGITUDINAL = ((0.25, 1.0), (0.1987, 1.357, 1.0))
_TRANSVERSE = ((0.3398, 2.7478, 1.0), (0.1539, 1.9754, 2.9958, 1.0))


class Channel(StrEnum):
    """Turbulence axes: u along the mean wind (longitudinal), v lateral and w vertical."""

    U = "u"
    V = "v"
    W = "w"


def _frozen(x: NDArray) -> NDArray:
    x = np.array(x)
    x.flags.writeable = False
    return x


@dataclass(frozen=True, eq=False)
class FormingFilter:
    """Continuous spatial state space ``dz/dx = A z + B ξ``, gust ``= C z`` (x in metres)."""

    channel: Channel
    sigma: float
    length: float
    a: FloatArray
    b: FloatArray
    c: FloatArray

    @property
    def order(self) -> int:
        return int(self.a.shape[0])


def forming_filter(channel: Channel | str, sigma: float, length: float) -> FormingFilter:
    """The MIL-F-8785C Von Kármán filter of one channel, as a spatial state space.

    Built in ζ = L s_x (controllable canonical form, O(1) coefficients whatever L), then scaled:
    ``A = A_ζ / L``, ``B = g B_ζ / L`` with gain g = σ√(2L/π) for u and σ√(L/π) for v, w.
    """
    channel = Channel(channel)
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
    if not (math.isfinite(length) and length > 0.0):
        raise ValueError(f"length must be finite and > 0, got {length!r}")
    num, den = _LONGITUDINAL if channel is Channel.U else _TRANSVERSE
    lead = den[0]
    n = len(den) - 1
    a_z = np.zeros((n, n))
    a_z[:-1, 1:] = np.eye(n - 1)
    a_z[-1, :] = -np.asarray(den[:0:-1]) / lead
    c_z = np.zeros((1, n))
    c_z[0, : len(num)] = np.asarray(num[::-1]) / lead
    b_z = np.zeros((n, 1))
    b_z[-1, 0] = 1.0
    gain = sigma * math.sqrt((2.0 if channel is Channel.U else 1.0) * length / math.pi)
    a, b = _frozen(a_z / length), _frozen(b_z * gain / length)
    return FormingFilter(channel, float(sigma), float(length), a, b, _frozen(c_z))


def filters_for(params: TurbulenceParameters) -> tuple[FormingFilter, FormingFilter, FormingFilter]:
    """The u, v and w filters for a set of MIL parameters."""
    (su, sv, sw), (lu, lv, lw) = params.sigmas, params.lengths
    return (
        forming_filter(Channel.U, su, lu),
        forming_filter(Channel.V, sv, lv),
        forming_filter(Channel.W, sw, lw),
    )


def _check_intensity(intensity: float) -> float:
    if not (math.isfinite(intensity) and intensity > 0.0):
        raise ValueError(f"intensity must be finite and > 0, got {intensity!r}")
    return float(intensity)


def stationary_covariance(f: FormingFilter, intensity: float = DEFAULT_INTENSITY) -> FloatArray:
    """Solve A P + P Aᵀ + q B Bᵀ = 0: the state covariance of the stationary process."""
    q = _check_intensity(intensity)
    p = scipy.linalg.solve_continuous_lyapunov(f.a, -q * (f.b @ f.b.T))
    return 0.5 * (p + p.T)


def stationary_variance(f: FormingFilter, intensity: float = DEFAULT_INTENSITY) -> float:
    """Gust variance C P Cᵀ (≈ 0.969σ² for u and 0.962σ² for v, w at the default intensity)."""
    return float((f.c @ stationary_covariance(f, intensity) @ f.c.T)[0, 0])


def _sqrt_psd(m: FloatArray) -> FloatArray:
    """A factor F with F Fᵀ = M for a symmetric PSD M (Cholesky fails on near-singular M)."""
    w, u = np.linalg.eigh(0.5 * (m + m.T))
    return u * np.sqrt(np.clip(w, 0.0, None))


@dataclass(frozen=True, eq=False)
class DiscreteFilter:
    """One step of Δ metres: ``z' = Φ z + F e`` with e ~ N(0, I_m); gust ``= C z``."""

    phi: FloatArray
    noise_factor: FloatArray
    c: FloatArray
    step_m: float
    modes: FloatArray | ComplexArray
    """Eigenvectors V of A (columns): Φ = V diag(exp(λΔ)) V⁻¹, used to vectorise generation."""
    mode_gains: FloatArray | ComplexArray
    """exp(λΔ), the per-step gains of the modes (real when the poles are)."""

    def state_noise_covariance(self) -> FloatArray:
        return self.noise_factor @ self.noise_factor.T

    def stationary_covariance(self) -> FloatArray:
        """Solve P = Φ P Φᵀ + Q_d (equal to the continuous P for the exact discretisation)."""
        p = scipy.linalg.solve_discrete_lyapunov(self.phi, self.state_noise_covariance())
        return 0.5 * (p + p.T)

    def stationary_variance(self) -> float:
        return float((self.c @ self.stationary_covariance() @ self.c.T)[0, 0])


def discretize(
    f: FormingFilter,
    step_m: float,
    *,
    intensity: float = DEFAULT_INTENSITY,
    noise: Literal["exact", "held"] = "exact",
) -> DiscreteFilter:
    """Discretise over a step of ``step_m`` metres of travel.

    ``exact`` (Van Loan): Φ = e^{AΔ}, Q_d = ∫₀^Δ e^{Aτ} q B Bᵀ e^{Aᵀτ} dτ, from one matrix
    exponential of [[-A, qBBᵀ], [0, Aᵀ]] Δ; the sampled process then has the continuous
    statistics exactly, at any Δ. ``held``: the noise η ~ N(0, q/Δ) is held over the step,
    z' = Φ z + Γ η with Γ = ∫₀^Δ e^{Aτ} dτ B; right only for Δ small against L.

    ``intensity`` is q. The classic wrong scalings of the temporal filter map onto it directly:
    η ~ N(0, 1/dt) is q = 1 (variance σ²/π ≈ 0.31σ²), η ~ N(0, 1) per step is q = dt.
    """
    q = _check_intensity(intensity)
    if not (math.isfinite(step_m) and step_m > 0.0):
        raise ValueError(f"step_m must be finite and > 0, got {step_m!r}")
    n = f.order
    if noise == "exact":
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = -f.a
        m[:n, n:] = q * (f.b @ f.b.T)
        m[n:, n:] = f.a.T
        e = scipy.linalg.expm(m * step_m)
        phi = e[n:, n:].T
        factor = _sqrt_psd(phi @ e[:n, n:])
    elif noise == "held":
        m = np.zeros((n + 1, n + 1))
        m[:n, :n] = f.a
        m[:n, n:] = f.b
        e = scipy.linalg.expm(m * step_m)
        phi = e[:n, :n]
        factor = e[:n, n:] * math.sqrt(q / step_m)
    else:
        raise ValueError(f"noise must be 'exact' or 'held', got {noise!r}")
    lam, vec = np.linalg.eig(f.a)
    if np.all(lam.imag == 0.0):  # the MIL filters' poles are real: keep generation real
        lam, vec = lam.real, vec.real
    vec = _frozen(vec)
    gains = np.exp(lam * step_m)
    return DiscreteFilter(_frozen(phi), _frozen(factor), f.c, float(step_m), vec, _frozen(gains))


def generate(
    d: DiscreteFilter,
    n_samples: int,
    rng: np.random.Generator | None = None,
    *,
    standard_noise: FloatArray | None = None,
    initial_state: FloatArray | None = None,
) -> FloatArray:
    """``n_samples`` gust values one step apart, starting in the stationary distribution.

    In the eigenbasis of A each mode is a first-order recursion, run compiled
    (:func:`_first_order`, the arithmetic of ``scipy.signal.lfilter([1], [1, -mu])`` without
    importing scipy.signal, 1.7 s of every ``fleet sim``); the result is the recursion
    z' = Φ z + F e.
    ``standard_noise`` (shape (m, n_samples - 1), N(0, 1)) and ``initial_state`` replace the
    draws from ``rng``, so a test can drive several step sizes with common random numbers.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples!r}")
    n, m = d.noise_factor.shape
    if (standard_noise is None or initial_state is None) and rng is None:
        raise ValueError("rng is needed unless standard_noise and initial_state are given")
    if initial_state is None:
        assert rng is not None
        z0 = _sqrt_psd(d.stationary_covariance()) @ rng.standard_normal(n)
    else:
        z0 = np.asarray(initial_state, dtype=float).reshape(n)
    if standard_noise is None:
        assert rng is not None
        e = rng.standard_normal((m, n_samples - 1))  # e[:, k] drives step k
    else:
        e = np.asarray(standard_noise, dtype=float)
        if e.shape != (m, n_samples - 1):
            raise ValueError(f"standard_noise must have shape {(m, n_samples - 1)}, got {e.shape}")
    modes, gains = d.modes, d.mode_gains
    inv = np.linalg.inv(modes)
    modal_noise = (inv @ d.noise_factor) @ e  # (n, k): noise in the eigenbasis, rows contiguous
    modal_z0 = inv @ z0
    out_gain = (d.c @ modes)[0]
    y = np.zeros(n_samples, dtype=modal_noise.dtype)
    zi = np.empty(n_samples, dtype=modal_noise.dtype)
    for i, mu in enumerate(gains):
        zi[0] = modal_z0[i]
        if n_samples > 1:
            zi[1:] = _first_order(np.ascontiguousarray(modal_noise[i]), mu, mu * modal_z0[i])
        y += out_gain[i] * zi
    return np.ascontiguousarray(y.real)


@njit(**JIT)
def _first_order(x, mu, state):
    """y[k] = x[k] + mu y[k-1] from ``state`` = mu y[-1], as lfilter's transposed direct form
    II computes it for b = [1], a = [1, -mu]: y = z + 1 x, then z = 0 x - (-mu) y."""
    y = np.empty_like(x)
    z = state
    for k in range(len(x)):
        y[k] = z + 1.0 * x[k]
        z = x[k] * 0.0 - y[k] * -mu
    return y


def spatial_response(f: FormingFilter, wavenumber: FloatArray) -> ComplexArray:
    """G(jΩ) = C (jΩ I - A)⁻¹ B at spatial frequencies Ω (rad/m)."""
    om = np.atleast_1d(np.asarray(wavenumber, dtype=float))
    lhs = 1j * om[:, None, None] * np.eye(f.order) - f.a
    sol = np.linalg.solve(lhs, np.broadcast_to(f.b.astype(complex), (om.size, *f.b.shape)))
    return (f.c @ sol)[:, 0, 0]


def temporal_response(f: FormingFilter, omega: FloatArray, airspeed: float) -> ComplexArray:
    """H(jω) = G(jω/V)/√V: the MIL temporal filter at airspeed V > 0 (ω in rad/s)."""
    if not (math.isfinite(airspeed) and airspeed > 0.0):
        raise ValueError(f"airspeed must be finite and > 0, got {airspeed!r}")
    return spatial_response(f, np.asarray(omega, dtype=float) / airspeed) / math.sqrt(airspeed)


def von_karman_spectrum(
    channel: Channel | str, sigma: float, length: float, wavenumber: FloatArray
) -> FloatArray:
    """Exact one-sided MIL-F-8785C spatial spectrum Φ(Ω), (m/s)² per rad/m."""
    om = np.asarray(wavenumber, dtype=float)
    x = (1.339 * length * om) ** 2
    if Channel(channel) is Channel.U:
        return 2.0 * sigma**2 * length / math.pi / (1.0 + x) ** (5.0 / 6.0)
    return sigma**2 * length / math.pi * (1.0 + 8.0 / 3.0 * x) / (1.0 + x) ** (11.0 / 6.0)


def autocorrelation(f: FormingFilter, lag_m: FloatArray) -> FloatArray:
    """Normalised correlation ρ(r) = C e^{A|r|} P Cᵀ / C P Cᵀ of the filter's gust."""
    r = np.abs(np.atleast_1d(np.asarray(lag_m, dtype=float)))
    p = stationary_covariance(f)
    lam, vec = np.linalg.eig(f.a)
    left = (f.c @ vec)[0]
    right = np.linalg.solve(vec, p @ f.c.T)[:, 0]
    rho = (np.exp(np.outer(r, lam)) @ (left * right)).real
    return rho / float((f.c @ p @ f.c.T)[0, 0])
