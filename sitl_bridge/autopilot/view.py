"""What the command handlers and the telemetry builders may read and change of one autopilot.

:class:`~sitl_bridge.autopilot.vehicle.EmulatedPx4` is the one implementation. The handlers
(:mod:`.commands`) and builders (:mod:`.telemetry`) are written against this Protocol, so they
know the vehicle's state, never the vehicle, and the vehicle imports them without a cycle.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from companion import frames
from sitl_bridge.autopilot.commander import Commander
from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.params import ParamStore
from sitl_bridge.autopilot.setup import Battery
from sitl_bridge.autopilot.snapshot import Snapshot
from sitl_bridge.autopilot.streams import StreamSchedule
from sitl_bridge.autopilot.timesync import TimeBase
from sitl_bridge.autopilot.wind_estimate import WindEstimate


class AutopilotView(Protocol):
    """One emulated PX4's state, as its handlers and builders see it."""

    sysid: int
    slot: int
    """Row of the shared plant."""
    plant: object
    clock: TimeBase
    now: float
    now_us: int
    counters: Counters
    commander: Commander
    params: ParamStore
    schedules: dict[int, StreamSchedule]
    """Stream table per link (``id(link)``)."""
    last_snapshot: Snapshot | None
    geodetic: frames.GeodeticOrigin
    local: frames.LocalFrame
    origin_lla: tuple
    alt_lift: float
    home_enu: np.ndarray
    battery: Battery
    applied_setpoint: np.ndarray
    ping_seq: int
    takeoff_request: float | None
    hold_target: np.ndarray | None
    wind_estimate: WindEstimate

    def boot_us(self, now_us: int) -> int: ...

    def offboard_valid(self, now: float | None = None) -> bool: ...

    def landed_state(self, landed: bool) -> int: ...

    def refuse_land(self) -> bool: ...
