"""What the autopilot tells the companion: PX4 modes, its own state, the latest telemetry.

Receive-side data only (``companion.link.px4`` fills them in and re-exports them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion import frames


class Px4Mode(Enum):
    """PX4 main/sub modes as (main, sub) of custom_mode = main << 16 | sub << 24."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    READY = (4, 1)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)
    UNKNOWN = (0, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def decode(cls, custom_mode: int) -> Px4Mode:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        # a dict lookup, not a scan of the members: the loop asks for the mode every tick
        return cls._value2member_map_.get((main, sub if main == 4 else 0), cls.UNKNOWN)


@dataclass(frozen=True)
class OwnState:
    """The vehicle's state from its autopilot, world ENU."""

    time_boot_ms: int
    """Autopilot time of the LOCAL_POSITION_NED it came from (simulated time in lockstep)."""
    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    yaw_rate: float
    received_monotonic: float
    """time.monotonic() when its LOCAL_POSITION_NED came off the socket (stamped by the
    transport): the start of the receipt -> setpoint latency, and the base of staleness."""


@dataclass
class Telemetry:
    """The latest of each message the companion uses, with arrival times."""

    heartbeat: object | None = None
    heartbeat_at: float = -math.inf
    local_position: object | None = None
    attitude: object | None = None
    extended_state: object | None = None
    sys_status: object | None = None
    home: object | None = None
    gps_origin: object | None = None
    system_time: object | None = None
    wind: object | None = None
    """The autopilot's wind estimate (WIND_COV: NED, m/s), as received; PX4 sends it only while
    its EKF estimates wind (multicopters: ``EKF2_DRAG_CTRL`` 1, once airborne)."""
    wind_at: float = -math.inf
    """time.monotonic() of its arrival (the transport's stamp)."""

    @property
    def mode(self) -> Px4Mode:
        return (
            Px4Mode.UNKNOWN
            if self.heartbeat is None
            else Px4Mode.decode(self.heartbeat.custom_mode)
        )

    @property
    def armed(self) -> bool:
        return bool(
            self.heartbeat and self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        )

    @property
    def landed(self) -> bool:
        if self.extended_state is None:
            return True
        return self.extended_state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    @property
    def system_status(self) -> int:
        return -1 if self.heartbeat is None else self.heartbeat.system_status


def yaw_rate_from_attitude(att) -> float:
    """World yaw rate (ENU, about up) from ATTITUDE's body rates by the ZYX kinematics."""
    cos_pitch = math.cos(att.pitch)
    if abs(cos_pitch) < 1e-3:
        return 0.0
    ned = (att.pitchspeed * math.sin(att.roll) + att.yawspeed * math.cos(att.roll)) / cos_pitch
    return -ned


def wind_telemetry(t: Telemetry, now: float, state_at: float | None = None) -> dict | None:
    """The wind estimate for the operator's telemetry (world ENU, m/s), or None when the
    autopilot never sent one or sent a non-finite one: no estimate, never a zero.
    ``behind_s``: how much older it is than the autopilot's newest state (``state_at``), which
    says whether the autopilot still sends it even while a lockstep clock stands still."""
    msg = t.wind
    if msg is None:
        return None
    ned = (msg.wind_x, msg.wind_y, msg.wind_z)
    if not all(math.isfinite(v) for v in ned):
        return None
    variance = msg.var_horiz if math.isfinite(msg.var_horiz) else None
    return {
        "velocity": [float(v) for v in frames.ned_to_enu(np.array(ned, dtype=float))],
        "var_horiz": variance,
        "age_s": round(max(0.0, now - t.wind_at), 3),
        "behind_s": None if state_at is None else round(max(0.0, state_at - t.wind_at), 3),
    }
