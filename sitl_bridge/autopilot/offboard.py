"""SET_POSITION_TARGET_LOCAL_NED as PX4's MAVLink receiver reads it, and the offboard signal.

PX4 turns each ignore bit into a NaN field, then counts the setpoint as valid when at least one of
position, velocity or acceleration has a finite component. Frames: LOCAL_NED (1) and BODY_NED
(8, the heading frame: position relative to the vehicle, vectors rotated by its yaw). Acceleration
flagged as FORCE is refused. Every valid setpoint is the offboard "proof of life", in any mode;
only in OFFBOARD does it reach the controller. Here the setpoint is converted once, at this
boundary, to world ENU (via :mod:`companion.frames`), the plant's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import frames
from companion.link.constants import (  # noqa: F401 (re-exported: the autopilot's names)
    FORCE,
    FRAME_BODY_NED,
    FRAME_LOCAL_NED,
    IGNORE_ACCELERATION,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
)

MAX_POSITION_M = 1.0e4
"""Farther than this from the local origin is not a setpoint but a bug (refused, counted)."""
MAX_SPEED_M_S = 50.0
"""Velocity components beyond this are refused."""
MAX_ACCELERATION_M_S2 = 50.0
"""Acceleration components beyond this (5 g) are refused; within it PX4 saturates by tilt."""
MAX_YAW_RATE_RAD_S = 50.0
"""Yaw-rate setpoints beyond this are refused."""


@dataclass(frozen=True)
class Setpoint:
    """A valid offboard setpoint in world ENU (NaN = not set), as the plant takes it."""

    position: tuple[float, float, float]
    """World ENU position, m."""
    velocity: tuple[float, float, float]
    """World ENU velocity, m/s."""
    acceleration: tuple[float, float, float]
    """World ENU acceleration, m/s²."""
    yaw: float
    """ENU heading, rad (counter-clockwise from east)."""
    yaw_rate: float
    """Yaw rate about world up, rad/s."""
    time_boot_ms: int
    """The sender's stamp (a lockstep companion stamps the tick it answers)."""


@dataclass(frozen=True)
class Rejected:
    """Why a setpoint was refused: ``reason`` is a counter name, ``text`` a STATUSTEXT."""

    reason: str
    """Counter key (``setpoint_frame``, ``setpoint_force``, ...)."""
    text: str
    """What PX4-style STATUSTEXT to send."""


def _field(value: float, ignored: bool) -> float:
    return math.nan if ignored else float(value)


def decode(
    msg, local: frames.LocalFrame, position_enu: np.ndarray, yaw_enu: float
) -> Setpoint | Rejected:
    """Validate one SET_POSITION_TARGET_LOCAL_NED; ``position_enu``/``yaw_enu`` are the vehicle's.

    ``msg`` needs the MAVLink fields (x..yaw_rate, type_mask, coordinate_frame, time_boot_ms).
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
        return Rejected(
            "setpoint_frame", f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported"
        )
    pos = np.array([_field(v, bool(mask & (1 << k))) for k, v in enumerate((msg.x, msg.y, msg.z))])
    vel = np.array(
        [_field(v, bool(mask & (8 << k))) for k, v in enumerate((msg.vx, msg.vy, msg.vz))]
    )
    acc = np.array(
        [_field(v, bool(mask & (64 << k))) for k, v in enumerate((msg.afx, msg.afy, msg.afz))]
    )
    yaw_ned = _field(msg.yaw, bool(mask & IGNORE_YAW))
    yaw_rate_ned = _field(msg.yaw_rate, bool(mask & IGNORE_YAW_RATE))
    values = np.concatenate([pos, vel, acc, [yaw_ned, yaw_rate_ned]])
    if np.isinf(values).any():
        return Rejected("setpoint_nonfinite", "SET_POSITION_TARGET_LOCAL_NED infinite value")
    if (
        np.nanmax(np.abs(pos), initial=0.0) > MAX_POSITION_M
        or np.nanmax(np.abs(vel), initial=0.0) > MAX_SPEED_M_S
        or np.nanmax(np.abs(acc), initial=0.0) > MAX_ACCELERATION_M_S2
        or (math.isfinite(yaw_rate_ned) and abs(yaw_rate_ned) > MAX_YAW_RATE_RAD_S)
    ):
        return Rejected("setpoint_out_of_range", "SET_POSITION_TARGET_LOCAL_NED out of range")
    has_pos, has_vel, has_acc = (bool(np.isfinite(a).any()) for a in (pos, vel, acc))
    if has_acc and mask & FORCE:
        return Rejected("setpoint_force", "SET_POSITION_TARGET_LOCAL_NED force not supported")
    if not (has_pos or has_vel or has_acc):
        return Rejected("setpoint_empty", "SET_POSITION_TARGET_LOCAL_NED invalid")

    if frame == FRAME_BODY_NED:
        heading = float(frames.yaw_enu_to_ned(yaw_enu))
        here_ned = local.to_ned(position_enu)
        pos = frames.heading_frame_to_ned(pos, heading) + here_ned
        vel = frames.heading_frame_to_ned(vel, heading)
        acc = frames.heading_frame_to_ned(acc, heading)
    world_pos = local.to_world(pos)
    world_vel = frames.ned_to_enu(vel)
    world_acc = frames.ned_to_enu(acc)
    yaw = float(frames.yaw_ned_to_enu(yaw_ned)) if math.isfinite(yaw_ned) else math.nan
    yaw_rate = float(frames.yaw_rate_enu_to_ned(yaw_rate_ned))  # the same sign flip both ways
    return Setpoint(
        tuple(float(v) for v in world_pos),  # type: ignore[arg-type]
        tuple(float(v) for v in world_vel),  # type: ignore[arg-type]
        tuple(float(v) for v in world_acc),  # type: ignore[arg-type]
        yaw,
        yaw_rate,
        int(msg.time_boot_ms),
    )


class OffboardSignal:
    """The last valid setpoint and when it came: PX4's offboard proof of life."""

    def __init__(self) -> None:
        self.setpoint: Setpoint | None = None
        self.received_at: float = -math.inf

    def refresh(self, setpoint: Setpoint, now: float) -> None:
        self.setpoint = setpoint
        self.received_at = now

    def age(self, now: float) -> float:
        return now - self.received_at

    def valid(self, now: float, loss_timeout_s: float) -> bool:
        """True while the last valid setpoint is younger than COM_OF_LOSS_T."""
        return self.setpoint is not None and self.age(now) <= loss_timeout_s
