"""What one emulated autopilot is told at boot, and how it differs from an idle PX4.

Plain data, read by the vehicle, the bridge and the telemetry builders.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from companion import frames


@dataclass(frozen=True)
class VehicleSetup:
    """What one emulated autopilot is told at boot."""

    vehicle_id: str
    """Fleet id (logs, stats)."""
    index: int
    """PX4 instance number: position in the fleet file, from 0."""
    slot: int
    """Row of the shared plant this vehicle flies."""
    geodetic: frames.GeodeticOrigin
    """Geodetic position of the world ENU origin."""
    local_origin_enu: tuple[float, float, float]
    """Where this autopilot's LOCAL_POSITION_NED origin (its EKF origin) sits in the world."""
    param_overrides: dict[str, float] = field(default_factory=dict)
    """Boot values overriding PX4's defaults ([sitl.params])."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key at boot (None: unsigned until SETUP_SIGNING)."""
    unsigned_allowed: frozenset[int] = frozenset()
    """Message ids accepted unsigned on a signed link."""
    role: str = ""
    """Fleet role (``leader`` / ``follower``), for the ground-truth file."""
    quirks: Quirks = field(default_factory=lambda: Quirks())
    """How this autopilot differs from an idle, freshly booted one ([sitl] quirk keys)."""

    @property
    def sysid(self) -> int:
        return self.index + 1


@dataclass(frozen=True)
class Quirks:
    """A real fleet's autopilots: booted at different moments, homes at other altitudes, and
    slow under load (px4-facts.md). The defaults are an idle PX4 booted with the bridge."""

    boot_offset_s: float = 0.0
    """This autopilot's boot clock reads this much more than the bridge's (whole ms)."""
    home_alt_offset_m: float = 0.0
    """Home, EKF origin and every altitude this autopilot reports sit this much above the
    fleet origin's datum (PX4 SIH's default home is 489.4 m)."""
    commander_delay_s: float = 0.0
    """Mode changes and arming/disarming are decided this long (simulated) after the request:
    DO_SET_MODE is acked ACCEPTED at once, its verdict and the arming ack come with the change."""
    missed_param_echoes: int = 0
    """The first this many PARAM_SET / PARAM_REQUEST_READ answers are not sent (set applies)."""
    refused_lands: int = 0
    """The first this many LAND requests are refused (TEMPORARILY_REJECTED)."""


@dataclass(frozen=True)
class Battery:
    """A fresh 1S pack; drain is not emulated."""

    voltage_mv: int = 4150
    """Cell voltage, mV."""
    current_ca: int = 150
    """Current, cA (1.5 A, about hover for a 60 g quadrotor)."""
    remaining: int = 100
    """State of charge, %."""
