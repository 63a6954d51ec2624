"""The control law's settings: ``[controller]`` of a fleet file, as the law reads it.

Defined here, below :mod:`companion.config`, because the law needs them and must not know about
fleet files: the loader fills them in from TOML and :mod:`companion.config.schema` re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class ControllerKind(StrEnum):
    SGASMC = "sgasmc"
    ASMC = "asmc"
    PID = "pid"


class NeighbourFeedforward(StrEnum):
    """How a follower treats its neighbours' accelerations in the expanded-error law."""

    BROADCAST = "broadcast"
    """Use the accelerations the neighbours broadcast on the mesh (their last commands)."""
    IGNORE = "ignore"
    """Drop them and let the adaptive gain absorb them as disturbance."""


@dataclass(frozen=True)
class SgasmcGains:
    """Single-gain adaptive sliding mode (paper eqs. 29-30)."""

    alpha: float = 4.0
    """Gain growth: K' = sqrt(alpha) |sigma|^1/2 - sqrt(beta) K^2."""
    beta: float = 0.125
    """Gain decay; small values keep the gain from collapsing between disturbances."""
    k0: float = 0.0
    """Initial adaptive gain K(0) >= 0."""


@dataclass(frozen=True)
class AsmcGains:
    """Classic adaptive sliding mode (Plestan et al. 2010): K' = k_bar |sigma| sign(|sigma| - eps).

    u = -K sat(sigma / boundary_layer); K never drops below ``k_min``.
    """

    adaptation_rate: float = 4.0
    """k_bar: how fast K grows while |sigma| exceeds ``epsilon``."""
    epsilon: float = 0.05
    """Sliding accuracy below which K decreases (without it the gain only ever grows)."""
    boundary_layer: float = 0.1
    """Width of the saturation that replaces sign(sigma), against chattering."""
    k_min: float = 0.1
    """Floor for K, keeps the law alive when the disturbance vanishes."""
    k0: float = 0.5
    """Initial gain."""


@dataclass(frozen=True)
class PidGains:
    """PID on the sliding variable sigma (a PI on sigma is exactly a PID on the error e)."""

    kp: float = 2.0
    """Proportional gain on sigma, 1/s."""
    ki: float = 1.0
    """Integral gain on sigma, 1/s^2."""
    kd: float = 0.0
    """Derivative gain on sigma (filtered), dimensionless."""
    derivative_filter_s: float = 0.05
    """Time constant of the first-order filter on d(sigma)/dt."""
    integral_limit: float = 2.0
    """Clamp on the integral term's contribution, m/s^2 (rad/s^2 on yaw)."""


@dataclass(frozen=True)
class CommandLimits:
    """Limits on what the law may ask of the autopilot; never sent beyond these."""

    max_acc_xy_m_s2: float = 4.0
    """Horizontal acceleration norm."""
    max_acc_up_m_s2: float = 4.0
    """Upward acceleration (on top of hover)."""
    max_acc_down_m_s2: float = 4.0
    """Downward acceleration; must stay below g or the autopilot loses thrust authority."""
    max_yaw_rate_rad_s: float = 2.0
    """Yaw-rate setpoint magnitude."""
    max_yaw_acc_rad_s2: float = 8.0
    """Yaw acceleration the law may command (integrated into the yaw-rate setpoint)."""


@dataclass(frozen=True)
class ControllerSection:
    kind: ControllerKind = ControllerKind.SGASMC
    """Which sliding-variable law runs: ``sgasmc`` (the paper), ``asmc`` or ``pid`` baselines."""
    rate_hz: float = 50.0
    """Control-loop rate. The paper steps at 100 Hz; companions default to 50 Hz."""
    sliding_lambda: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0)
    """Surface slope lambda per axis (x, y, z, yaw): sigma = e' + lambda e. TOML key ``lambda``."""
    collision_avoidance: bool = True
    """Expanded containment error e_ac = (I + L_N) e_c; false = plain e_c (paper Fig. 8a)."""
    neighbour_feedforward: NeighbourFeedforward = NeighbourFeedforward.BROADCAST
    """Whether followers use neighbours' broadcast accelerations (see the control-math note)."""
    sgasmc: SgasmcGains = field(default_factory=SgasmcGains)
    """Gains of the paper's law."""
    asmc: AsmcGains = field(default_factory=AsmcGains)
    """Gains of the ASMC baseline."""
    pid: PidGains = field(default_factory=PidGains)
    """Gains of the PID baseline."""
    limits: CommandLimits = field(default_factory=CommandLimits)
    """Command limits (saturation freezes the adaptive gains)."""
    drag_per_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Linear drag of the airframe the autopilot flies, 1/s per axis (x, y, z); the setpoint adds
    drag × velocity back (:mod:`companion.control.actuation`). TOML key ``drag_compensation``.
    0 = none: the paper's 60 g vehicle leaves its rotor drag to the disturbance term."""
