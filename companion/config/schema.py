"""The fleet configuration as frozen dataclasses: what every vehicle of a fleet agrees on.

One TOML file describes a whole fleet. Each companion reads the same file and picks its own
vehicle out of it, which is what lets every follower compute every containment weight without
talking to anyone. Sections only the simulator needs (``[sim]``, ``[wind]``, ``[airframe]``) are
validated by :mod:`sitl_bridge.config`; subsystems (mesh, MQTT bus, safety filter) validate
their own tables too. All are kept here raw.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from companion.config.reader import ConfigError
from companion.control.mission import Formation, Segment
from companion.frames import GeodeticOrigin


class Role(StrEnum):
    LEADER = "leader"
    FOLLOWER = "follower"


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
class FleetSection:
    name: str
    """Fleet name; part of every MQTT topic, so keep it short and URL-safe."""
    safety_distance_m: float
    """Minimum allowed distance between any two vehicles (centre to centre), metres."""
    origin: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    """Geodetic position of the local ENU origin (where GLOBAL_POSITION_INT is anchored)."""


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


@dataclass(frozen=True)
class VehicleEntry:
    id: str
    """Vehicle name used everywhere (logs, MQTT topics, neighbour lists)."""
    role: Role
    """``leader`` (tracks the virtual leader in formation) or ``follower`` (containment)."""
    neighbours: tuple[str, ...]
    """Vehicles this one *receives* state from in the control law (a_ij = 1); empty for leaders."""
    initial: tuple[float, float, float, float]
    """Initial [x, y, z, yaw] in world ENU (m, m, m, rad)."""
    index: int
    """Position in the file, from 0: PX4 instance number, so MAV_SYS_ID = index + 1."""
    mavlink_url: str
    """Autopilot link for the companion (default ``udpin:0.0.0.0:<14540 + index>``, PX4 SITL's)."""
    mesh_address: tuple[str, int]
    """UDP (host, port) where this vehicle's companion receives mesh packets."""


@dataclass(frozen=True)
class MeshSection:
    host: str = "127.0.0.1"
    """Default host of every vehicle's mesh socket (a vehicle's own ``mesh`` key overrides it)."""
    base_port: int = 15540
    """Vehicle k listens on base_port + k unless it sets ``mesh``."""


@dataclass(frozen=True)
class MissionSection:
    duration_s: float
    """Total mission length."""
    start: tuple[float, float, float]
    """Virtual leader's initial position (ENU, m)."""
    yaw_rad: float
    """Virtual leader's heading (ENU yaw)."""
    segments: tuple[Segment, ...]
    """Virtual-leader trajectory, in time order."""
    formations: tuple[Formation, ...]
    """Leader formations, in time order; the first applies from t = 0."""


@dataclass(frozen=True)
class FleetConfig:
    """A whole fleet: every vehicle's companion and the simulator read the same object."""

    source: Path | None
    """File it was read from (None when built in code)."""
    fleet: FleetSection
    controller: ControllerSection
    mesh: MeshSection
    mission: MissionSection
    vehicles: tuple[VehicleEntry, ...]
    """In file order (which fixes PX4 instance numbers and ports)."""
    subsystem_tables: Mapping[str, Any] = field(default_factory=dict)
    """Raw top-level tables each subsystem validates itself (``[sim]``, ``[wind]``, ``[mesh]``,
    ``[mqtt]``, ...); see ``companion.config.loader.SUBSYSTEM_SECTIONS``."""

    def vehicle(self, vehicle_id: str) -> VehicleEntry:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        known = ", ".join(v.id for v in self.vehicles)
        raise ConfigError(f"vehicle {vehicle_id!r} is not in this fleet (vehicles: {known})")

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles)

    @property
    def leaders(self) -> tuple[VehicleEntry, ...]:
        return tuple(v for v in self.vehicles if v.role is Role.LEADER)

    @property
    def followers(self) -> tuple[VehicleEntry, ...]:
        return tuple(v for v in self.vehicles if v.role is Role.FOLLOWER)
