"""The MAVLink numbers both ends of the link use, named once from pymavlink's dialect.

The companion's setpoint mask and the emulated autopilot's reading of it come from the same
names here, so the two cannot disagree on a bit.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
"""SET_POSITION_TARGET_LOCAL_NED frame 1: the autopilot's local NED frame."""
FRAME_BODY_NED = mavlink.MAV_FRAME_BODY_NED
"""Frame 8, the heading frame: position relative to the vehicle, vectors rotated by its yaw."""

IGNORE_POSITION = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
"""type_mask bits: ignore x, y, z."""
IGNORE_VELOCITY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
"""type_mask bits: ignore vx, vy, vz."""
IGNORE_ACCELERATION = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
"""type_mask bits: ignore afx, afy, afz."""
FORCE = mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
"""type_mask bit: the acceleration fields are a force (PX4 refuses it)."""
IGNORE_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
"""type_mask bit: ignore yaw."""
IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
"""type_mask bit: ignore yaw_rate."""

ACCELERATION_YAW_RATE_MASK = IGNORE_POSITION | IGNORE_VELOCITY | IGNORE_YAW
"""What the companion sends: acceleration + yaw rate (PX4 flies acceleration-only setpoints)."""
