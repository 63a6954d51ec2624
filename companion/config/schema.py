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
from companion.control.settings import (  # re-exported: the fleet file's [controller]
    AsmcGains,
    CommandLimits,
    ControllerKind,
    ControllerSection,
    NeighbourFeedforward,
    PidGains,
    SgasmcGains,
)
from companion.frames import GeodeticOrigin

__all__ = [
    "AsmcGains",
    "CommandLimits",
    "ControllerKind",
    "ControllerSection",
    "FleetConfig",
    "FleetSection",
    "MeshSection",
    "MissionSection",
    "NeighbourFeedforward",
    "PidGains",
    "Role",
    "SgasmcGains",
    "VehicleEntry",
]


class Role(StrEnum):
    LEADER = "leader"
    FOLLOWER = "follower"


@dataclass(frozen=True)
class FleetSection:
    name: str
    """Fleet name; part of every MQTT topic, so keep it short and URL-safe."""
    safety_distance_m: float
    """Minimum allowed distance between any two vehicles (centre to centre), metres."""
    origin: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    """Geodetic position of the local ENU origin (where GLOBAL_POSITION_INT is anchored)."""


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
