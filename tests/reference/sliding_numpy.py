"""The numpy form before issue 11's kernels: the oracle of tests/unit/test_control_kernels.py.

Laws for the auxiliary input u(sigma): the paper's SGASMC and the two baselines.

All three share the feedback-linearised structure around them (the closed loop is
sigma' = u + disturbance), so they are interchangeable behind :class:`SlidingLaw`. Arrays are
shaped (agents, 4): one independent scalar law per axis x, y, z, yaw (diagonal gains).

The split between :meth:`~SlidingLaw.output` and :meth:`~SlidingLaw.update` is for anti-windup:
the caller first forms the command from the current gains, saturates it, and only then lets the
gains integrate. On a saturated axis a gain (or integral) may shrink but not grow: freezing it
outright, as the control-math note words it, can lock in a gain that keeps the command
saturated (seen with ASMC, whose gain then never came back down).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from companion.control.settings import (
    AsmcGains,
    ControllerKind,
    ControllerSection,
    PidGains,
    SgasmcGains,
)


class SlidingLaw(Protocol):
    gains: np.ndarray
    """(agents, 4) the gain that scales the law now (adaptive K; PID: its kp)."""

    def output(self, sigma: np.ndarray) -> np.ndarray:
        """u for the sliding variable sigma, with the gains as they are."""
        ...

    def update(self, sigma: np.ndarray, dt: float, freeze: np.ndarray) -> None:
        """Integrate internal states over dt; where ``freeze`` (saturated) only downwards."""
        ...


def _finite_or_zero(x: np.ndarray) -> np.ndarray:
    """A NaN sigma (a corrupt neighbour state) must never reach a gain: it stays where it was."""
    return np.where(np.isfinite(x), x, 0.0)


def signed_sqrt(x: np.ndarray) -> np.ndarray:
    """|x|^(1/2) sign(x): continuous at 0, so no boundary layer is needed."""
    return np.sign(x) * np.sqrt(np.abs(x))


class Sgasmc:
    """Single-gain adaptive sliding mode (paper eqs. 29-30).

    u  = -2 K |sigma|^1/2 sign(sigma) - (K^2 / 2) sigma
    K' = alpha^1/2 |sigma|^1/2 - beta^1/2 K^2,   K >= 0

    The decay term -beta^1/2 K^2 is what keeps K from overestimating: once sigma is small the gain
    falls back to the level the disturbance actually needs.
    """

    def __init__(self, gains: SgasmcGains, shape: tuple[int, int]) -> None:
        self._sqrt_alpha = np.sqrt(gains.alpha)
        self._sqrt_beta = np.sqrt(gains.beta)
        self.gains = np.full(shape, gains.k0)

    def output(self, sigma: np.ndarray) -> np.ndarray:
        k = self.gains
        return -2.0 * k * signed_sqrt(sigma) - 0.5 * k * k * sigma

    def update(self, sigma: np.ndarray, dt: float, freeze: np.ndarray) -> None:
        k = self.gains
        k_dot = self._sqrt_alpha * np.sqrt(np.abs(sigma)) - self._sqrt_beta * k * k
        k_dot = np.where(freeze, np.minimum(k_dot, 0.0), k_dot)
        np.maximum(k + dt * _finite_or_zero(k_dot), 0.0, out=k)


class Asmc:
    """Classic adaptive sliding mode after Plestan et al. (2010), the paper's ASMC stand-in.

    u  = -K sat(sigma / phi)
    K' = k_bar |sigma| sign(|sigma| - eps),   K >= k_min

    The gain grows while the state is outside the accuracy band eps and shrinks inside it; the
    boundary layer phi replaces sign() against chattering.
    """

    def __init__(self, gains: AsmcGains, shape: tuple[int, int]) -> None:
        self._p = gains
        self.gains = np.full(shape, max(gains.k0, gains.k_min))

    def output(self, sigma: np.ndarray) -> np.ndarray:
        return -self.gains * np.clip(sigma / self._p.boundary_layer, -1.0, 1.0)

    def update(self, sigma: np.ndarray, dt: float, freeze: np.ndarray) -> None:
        mag = np.abs(sigma)
        k_dot = self._p.adaptation_rate * mag * np.sign(mag - self._p.epsilon)
        k_dot = np.where(freeze, np.minimum(k_dot, 0.0), k_dot)
        np.maximum(self.gains + dt * _finite_or_zero(k_dot), self._p.k_min, out=self.gains)


class PidOnSurface:
    """PID on sigma: u = -(kp sigma + ki int(sigma) + kd d(sigma)/dt).

    With sigma = e' + lambda e, a PI on sigma is a PID on e (Kp = kp lambda + ki,
    Ki = ki lambda, Kd = kp + lambda), so this baseline is the textbook PID in the same structure.
    The derivative is of a first-order-filtered sigma; the integral is clamped and frozen while
    the command saturates.
    """

    def __init__(self, gains: PidGains, shape: tuple[int, int]) -> None:
        self._p = gains
        self.gains = np.full(shape, gains.kp)
        self._integral = np.zeros(shape)
        self._filtered = np.zeros(shape)
        self._derivative = np.zeros(shape)
        self._primed = False

    def output(self, sigma: np.ndarray) -> np.ndarray:
        p = self._p
        integral_term = np.clip(p.ki * self._integral, -p.integral_limit, p.integral_limit)
        return -(p.kp * sigma + integral_term + p.kd * self._derivative)

    def update(self, sigma: np.ndarray, dt: float, freeze: np.ndarray) -> None:
        p = self._p
        # Conditional integration: on a saturated axis only unwinding steps are taken.
        winding = np.sign(sigma) == np.sign(self._integral)
        self._integral += np.where(freeze & winding, 0.0, dt * _finite_or_zero(sigma))
        if p.ki > 0.0:
            bound = p.integral_limit / p.ki
            np.clip(self._integral, -bound, bound, out=self._integral)
        if not self._primed:
            self._filtered[...] = sigma
            self._primed = True
        a = dt / (p.derivative_filter_s + dt)
        previous = self._filtered.copy()
        self._filtered += a * _finite_or_zero(sigma - self._filtered)
        self._derivative = (self._filtered - previous) / dt


def make_law(
    section: ControllerSection, agents: int, kind: ControllerKind | None = None
) -> SlidingLaw:
    """The law the config asks for (or ``kind``), sized for ``agents`` vehicles."""
    kind = kind or section.kind
    shape = (agents, 4)
    if kind is ControllerKind.SGASMC:
        return Sgasmc(section.sgasmc, shape)
    if kind is ControllerKind.ASMC:
        return Asmc(section.asmc, shape)
    return PidOnSurface(section.pid, shape)
