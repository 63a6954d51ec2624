"""Frame conversions: known values and round trips (ENU inside, NED at the MAVLink boundary)."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from companion import frames

finite = st.floats(-1e4, 1e4, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)


def test_enu_to_ned_known_values():
    np.testing.assert_allclose(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_yaw_known_values():
    # Facing east: ENU yaw 0, NED yaw 90 deg; facing north: ENU 90 deg, NED 0.
    assert math.isclose(frames.yaw_enu_to_ned(0.0), math.pi / 2)
    assert math.isclose(frames.yaw_enu_to_ned(math.pi / 2), 0.0, abs_tol=1e-12)
    assert math.isclose(abs(frames.yaw_enu_to_ned(-math.pi / 2)), math.pi)


@given(vec3)
def test_vector_round_trip(v):
    np.testing.assert_allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)


@given(st.floats(-20, 20, allow_nan=False))
def test_yaw_round_trip(yaw):
    back = frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(yaw))
    assert math.isclose(math.cos(back), math.cos(yaw), abs_tol=1e-9)
    assert math.isclose(math.sin(back), math.sin(yaw), abs_tol=1e-9)
    assert -math.pi < back <= math.pi


def _rotation(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@given(st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-3))
def test_quaternion_conversion_maps_body_vectors_consistently(q):
    q = np.asarray(q) / np.linalg.norm(q)
    q_ned = frames.quat_enu_flu_to_ned_frd(q)
    body_flu = np.array([0.3, -1.2, 2.0])
    world_enu = _rotation(q) @ body_flu
    world_ned = _rotation(q_ned) @ frames.body_flu_to_frd(body_flu)
    np.testing.assert_allclose(world_ned, frames.enu_to_ned(world_enu), atol=1e-9)
    back = frames.quat_ned_frd_to_enu_flu(q_ned)
    np.testing.assert_allclose(_rotation(back), _rotation(q), atol=1e-9)


def test_level_attitude_keeps_heading_meaning():
    q = frames.quat_from_yaw(0.0)  # nose east, level
    roll, pitch, yaw = frames.quat_to_euler(frames.quat_enu_flu_to_ned_frd(q))
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert math.isclose(yaw, math.pi / 2)


@given(vec3)
def test_geodetic_round_trip(v):
    origin = frames.GeodeticOrigin()
    lla = frames.enu_to_geodetic(origin, v)
    np.testing.assert_allclose(frames.geodetic_to_enu(origin, lla), v, atol=1e-6)


def test_geodetic_scale():
    origin = frames.GeodeticOrigin(lat_deg=0.0, lon_deg=0.0, alt_m=0.0)
    lat, lon, _ = frames.enu_to_geodetic(origin, [0.0, 1852.0, 0.0])
    assert math.isclose(lat, 1.0 / 60.0, rel_tol=1e-2)  # a nautical mile is ~1 arc minute
    assert lon == 0.0


@given(st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-3), vec3)
def test_quat_rotate_matches_rotation_matrix_and_inverts(q, v):
    q = np.asarray(q) / np.linalg.norm(q)
    np.testing.assert_allclose(frames.quat_rotate(q, v), _rotation(q) @ np.asarray(v), atol=1e-6)
    np.testing.assert_allclose(frames.world_to_body(q, frames.quat_rotate(q, v)), v, atol=1e-6)


def test_heading_frame_known_values():
    # Facing east (NED yaw 90 deg): body-forward is east, body-right is south.
    fwd = frames.heading_frame_to_ned([1.0, 0.0, 0.5], math.pi / 2)
    right = frames.heading_frame_to_ned([0.0, 1.0, 0.0], math.pi / 2)
    np.testing.assert_allclose(fwd, [0.0, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(right, [-1.0, 0.0, 0.0], atol=1e-12)


@given(vec3, vec3)
def test_local_frame_round_trip_and_origin(origin, p):
    frame = frames.LocalFrame(origin)
    np.testing.assert_allclose(frame.to_world(frame.to_ned(p)), p, atol=1e-6)
    np.testing.assert_allclose(frame.to_ned(origin), [0.0, 0.0, 0.0], atol=1e-9)


def test_local_frame_known_value():
    frame = frames.LocalFrame((1.0, 2.0, 0.0))
    # 3 m east, 1 m north and 2 m up of the origin is NED (1, 3, -2).
    np.testing.assert_allclose(frame.to_ned([4.0, 3.0, 2.0]), [1.0, 3.0, -2.0])


def test_an_autopilot_frame_takes_heights_from_its_home_not_from_a_datum():
    """PX4 SIH: EKF origin and home 1.4 m above the fleet file's 488 m datum, 3 m east of the
    fleet origin; standing on its home the vehicle is at z = 0, not 1.4."""
    from companion.frames import (
        GeodeticOrigin,
        autopilot_local_frame,
        enu_to_geodetic,
        home_mismatch,
    )

    fleet = GeodeticOrigin(47.397742, 8.545594, 488.0)
    lla = enu_to_geodetic(fleet, [3.0, 0.0, 1.4])
    frame = autopilot_local_frame(fleet, lla, (0.0, 0.0, 0.0))
    on_ground = frame.to_world(np.array([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(on_ground, [3.0, 0.0, 0.0], atol=1e-6)
    # a home 0.5 m below the EKF origin (NED z = +0.5): 2 m up in local NED is 1.5 m above home
    frame = autopilot_local_frame(fleet, lla, (0.0, 0.0, 0.5))
    assert abs(frame.to_world(np.array([0.0, 0.0, -2.0]))[2] - 2.5) < 1e-9
    horizontal, vertical = home_mismatch(fleet, lla, (3.0, 0.0, 0.0))
    assert horizontal < 1e-6 and abs(vertical - 1.4) < 1e-6
    horizontal, _ = home_mismatch(fleet, lla, (0.0, 4.0, 0.0))
    assert abs(horizontal - 5.0) < 1e-6
