"""What the companion derives from the fleet file for its parts before it opens anything.

Small pure helpers of :mod:`companion.app`: how many latencies the mesh keeps, whether a safety
filter runs, where the autopilot's local frame and home are, whether the mesh is all loopback.
"""

from __future__ import annotations

from companion.config import FleetConfig
from companion.control.safety import SafetyFilter
from companion.frames import LocalFrame
from companion.mesh import MeshSettings
from companion.safety_settings import parse_safety_section
from companion.settings import LinkSettings, LocalFrameRule


def latency_samples(config: FleetConfig, mesh: MeshSettings) -> int:
    """Room for every accepted packet's latency over the mission (plus a minute), capped."""
    per_s = mesh.rate_hz * (len(config.vehicles) - 1)
    return int(min(2_000_000, max(8192, per_s * (config.mission.duration_s + 60.0))))


def safety_filter(config: FleetConfig, *, lockstep: bool = False) -> SafetyFilter | None:
    """The vehicle's safety filter (None when off or alone); lockstep ticks are exact, so a
    neighbour's broadcast command is known to hold for one period (docs/safety.md)."""
    settings = parse_safety_section(config, exact_ticks=lockstep)
    if not settings.enabled or len(config.vehicles) < 2:
        return None
    return SafetyFilter(settings, config.controller.limits, config.fleet.safety_distance_m)


def known_local_frame(settings: LinkSettings, vehicle) -> LocalFrame | None:
    if settings.local_frame is LocalFrameRule.SHARED:
        return LocalFrame()
    if settings.local_frame is LocalFrameRule.INITIAL:
        return LocalFrame(tuple(vehicle.initial[:3]))
    return None  # learnt from GPS_GLOBAL_ORIGIN and HOME_POSITION


def expected_home(settings: LinkSettings, vehicle) -> tuple[float, float, float] | None:
    """Where the vehicle's home must be (GNSS frames only: the others take it as given)."""
    if settings.local_frame is not LocalFrameRule.GPS_ORIGIN:
        return None
    return (float(vehicle.initial[0]), float(vehicle.initial[1]), 0.0)


def all_loopback(config: FleetConfig) -> bool:
    return all(
        v.mesh_address[0].startswith("127.") or v.mesh_address[0] == "localhost"
        for v in config.vehicles
    )
