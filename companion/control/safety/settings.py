"""The safety filter's settings: which filter runs and the margins its guarantee rests on.

Every vehicle of a fleet reads the same file, so every vehicle runs the same filter with the same
margins; that is what lets a pair split the responsibility for staying apart (see
``docs/safety.md``). Read from a fleet file's ``[safety]`` by :mod:`companion.safety_settings`,
above the fleet-file layer, so the filter knows nothing of TOML.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class FilterKind(StrEnum):
    CBF = "cbf"
    """High-order control barrier functions solved as a small QP on every command."""
    OFF = "off"
    """Commands go to the autopilot as the law computed them (the paper's method alone)."""


@dataclass(frozen=True)
class SafetySettings:
    """Margins and gains of the separation filter; defaults measured on the 6-DOF plant."""

    filter: FilterKind = FilterKind.CBF
    """``cbf`` filters every command; ``off`` passes commands through untouched."""
    k1: float = 4.0
    """Class-K gain of the first barrier level psi1 = h' + k1 h, 1/s (how fast a pair may close)."""
    k2: float = 8.0
    """Class-K gain of the second level psi1' + k2 psi1 >= 0, 1/s (how late braking may start)."""
    detour_gain: float = 1.0
    """Fraction of the acceleration a barrier blocks that is turned to the vehicle's right
    (horizontal, across the line to the blocker): pairs pass instead of stalling nose to nose."""
    stall_speed_m_s: float = 0.3
    """Below this speed a blocked vehicle counts as stalled and detours (see ``detour_gain``)."""
    share: float = 0.5
    """Fraction of a cooperating pair's constraint each vehicle enforces (1 = each takes it all)."""
    margin_m: float = 0.05
    """Distance kept on top of ``fleet.safety_distance_m`` for sampling and model error, m."""
    disturbance_m_s2: float = 0.75
    """Bound on each vehicle's acceleration error against the model (wind, drag, lag shape)."""
    actuation_delay_s: float = 0.05
    """Dead time theta of the autopilot's horizontal acceleration response, s."""
    actuation_lag_s: float = 0.08
    """First-order time constant T of that response after the dead time, s."""
    actuation_delay_z_s: float = 0.03
    """Dead time of the vertical response (thrust acts without tilting first), s."""
    actuation_lag_z_s: float = 0.0
    """First-order time constant of the vertical response, s."""
    silent_after_s: float = 0.5
    """State age beyond which a vehicle counts as silent (an obstacle, no longer cooperating)."""
    silent_speed_m_s: float = 6.0
    """Speed at which a silent vehicle's uncertainty ball grows (its autopilot's limit), m/s."""
    silent_stops: bool = True
    """The fleet's offboard-loss action stops a silent vehicle (``[link] offboard_loss_action``
    Hold or Land): its ball stops growing once the failsafe has braked it (section 5)."""
    silent_loss_timeout_s: float = 1.0
    """How long a silent vehicle's autopilot keeps flying its last setpoint before the failsafe:
    ``[link] offboard_loss_timeout_s`` (COM_OF_LOSS_T, PX4 default 1 s) plus one control tick."""
    silent_brake_m_s2: float = 1.5
    """Deceleration a stopping silent vehicle is assumed to reach at least, m/s^2 (PX4 Hold
    brakes at MPC_ACC_HOR, 3 m/s^2 by default; half of it leaves room for wind)."""
    silent_hold_m: float = 0.1
    """How far a stopped silent vehicle may wander from its stop point in wind, m (PX4 Hold in
    the paper's moderate turbulence: 3 cm measured); added while it brakes."""
    command_hold_s: float = 0.0
    """How long a heard vehicle's broadcast command is known to stay in force after its state's
    stamp, s: only an older state's acceleration may have moved from it (0: at any moment, the
    worst case). One control period where ticks are exact (``fleet sim``, lockstep)."""
    radius_m: float = 6.0
    """Vehicles farther than this (predicted centre distance) are not considered, m."""
    polygon_sides: int = 16
    """Sides of the inscribed polygon replacing the horizontal acceleration circle in the QP."""

    @property
    def enabled(self) -> bool:
        return self.filter is FilterKind.CBF
