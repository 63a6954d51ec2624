"""SET_POSITION_TARGET_LOCAL_NED as PX4 reads it: masks, frames, FORCE, NaN, ranges, ENU."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.frames import LocalFrame
from sitl_bridge.autopilot import offboard

NAN = math.nan
ACCEL_ONLY = 3135  # MAVSDK's set_acceleration_ned mask (0x0C3F)
VELOCITY_YAW = 0x09C7  # position, acceleration and yaw rate ignored


def _msg(mask, values=(0.0,) * 11, frame=1, t=0):
    x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate = values
    return mavlink.MAVLink_set_position_target_local_ned_message(
        t, 1, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate
    )


def _decode(msg, origin=(0.0, 0.0, 0.0), here=(0.0, 0.0, 1.0), yaw=0.0):
    return offboard.decode(msg, LocalFrame(origin), np.array(here), yaw)


def test_acceleration_only_becomes_enu_acceleration_and_nothing_else():
    sp = _decode(_msg(ACCEL_ONLY, (9.0,) * 6 + (1.5, -0.5, -2.0, 1.0, 1.0)))
    assert isinstance(sp, offboard.Setpoint)
    np.testing.assert_allclose(sp.acceleration, [-0.5, 1.5, 2.0])  # NED (N, E, D) -> ENU
    assert all(math.isnan(v) for v in (*sp.position, *sp.velocity, sp.yaw, sp.yaw_rate))


def test_velocity_and_yaw_from_ned():
    sp = _decode(_msg(VELOCITY_YAW, (0, 0, 0, 1.0, 0.0, -0.5, 0, 0, 0, 0.0, 0)))
    np.testing.assert_allclose(sp.velocity, [0.0, 1.0, 0.5])
    assert math.isclose(sp.yaw, math.pi / 2)  # facing north


def test_position_is_relative_to_the_local_origin():
    sp = _decode(_msg(0x0DF8, (1.0, 2.0, -3.0) + (0,) * 8), origin=(10.0, 20.0, 0.0))
    np.testing.assert_allclose(sp.position, [12.0, 21.0, 3.0])


def test_body_ned_rotates_by_heading_and_offsets_position():
    # Heading east (ENU yaw 0): forward 1 m is east; body velocity forward is east.
    sp = _decode(
        _msg(0x0DC0, (1.0, 0.0, 0.0, 2.0, 0.0, 0.0) + (0,) * 5, frame=8), here=(5.0, 5.0, 1.0)
    )
    np.testing.assert_allclose(sp.position, [6.0, 5.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(sp.velocity, [2.0, 0.0, 0.0], atol=1e-9)


def test_nan_in_a_used_field_leaves_that_axis_unset():
    sp = _decode(_msg(0x0DC7, (0, 0, 0, 1.0, NAN, 0.0, 0, 0, 0, 0, 0)))
    assert math.isnan(sp.velocity[0]) and sp.velocity[1] == 1.0


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (_msg(ACCEL_ONLY | offboard.FORCE), "setpoint_force"),
        (_msg(ACCEL_ONLY, frame=7), "setpoint_frame"),
        (_msg(ACCEL_ONLY, frame=9), "setpoint_frame"),
        (_msg(0x0FFF), "setpoint_empty"),
        (_msg(ACCEL_ONLY, (NAN,) * 11), "setpoint_empty"),
        (_msg(ACCEL_ONLY, (0,) * 6 + (math.inf, 0, 0, 0, 0)), "setpoint_nonfinite"),
        (_msg(ACCEL_ONLY, (0,) * 6 + (1e6, 0, 0, 0, 0)), "setpoint_out_of_range"),
        (_msg(0x0DF8, (1e7, 0, 0) + (0,) * 8), "setpoint_out_of_range"),
    ],
)
def test_refusals_are_named(msg, reason):
    result = _decode(msg)
    assert isinstance(result, offboard.Rejected)
    assert result.reason == reason
    assert result.text.startswith("SET_POSITION_TARGET_LOCAL_NED")


def test_inf_in_an_ignored_field_is_harmless():
    assert isinstance(_decode(_msg(ACCEL_ONLY, (math.inf,) * 6 + (0,) * 5)), offboard.Setpoint)


def test_signal_validity_is_com_of_loss_t():
    signal = offboard.OffboardSignal()
    assert not signal.valid(0.0, 1.0)
    sp = _decode(_msg(ACCEL_ONLY))
    signal.refresh(sp, 10.0)
    assert signal.valid(10.99, 1.0)
    assert not signal.valid(11.01, 1.0)
