"""The one place that knows about frames.

Everything inside quadfleet works in the world **ENU** frame (x east, y north, z up) with **FLU**
body axes (x forward, y left, z up); MAVLink speaks **NED** (x north, y east, z down) with **FRD**
body axes. Conversions happen here and only at the MAVLink boundary, so a sign error can live in
exactly one file. All functions accept arrays with the vector on the last axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_SQRT_HALF = math.sqrt(0.5)
# World ENU -> NED is a rotation by pi about (1, 1, 0)/sqrt(2); body FLU <-> FRD is pi about x.
_Q_NED_FROM_ENU = np.array([0.0, _SQRT_HALF, _SQRT_HALF, 0.0])
_Q_FLU_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap radians to [-pi, pi): the cheap form for arrays in the control loop and the plants."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def wrap_angle(angle):
    """Wrap radians to (-pi, pi] (scalars or arrays; the convention of the MAVLink boundary)."""
    wrapped = wrap(np.asarray(angle, dtype=float))
    wrapped = np.where(wrapped == -np.pi, np.pi, wrapped)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def enu_to_ned(vector):
    """World vector ENU -> NED: (x_N, y_E, z_D) = (y_ENU, x_ENU, -z_ENU)."""
    v = np.asarray(vector, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(vector):
    """World vector NED -> ENU (the same swap; it is its own inverse)."""
    return enu_to_ned(vector)


def yaw_enu_to_ned(yaw_enu):
    """Heading: ENU yaw is counter-clockwise from east, NED yaw clockwise from north."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_enu, dtype=float))


def yaw_ned_to_enu(yaw_ned):
    """Inverse of :func:`yaw_enu_to_ned` (the map is an involution)."""
    return yaw_enu_to_ned(yaw_ned)


def yaw_rate_enu_to_ned(rate_enu):
    """Yaw rate about up (ENU) -> about down (NED)."""
    return -np.asarray(rate_enu, dtype=float)


def body_flu_to_frd(vector):
    """Body vector (angular rate, force) FLU <-> FRD: (x, -y, -z)."""
    v = np.asarray(vector, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def quat_multiply(a, b):
    """Hamilton product of quaternions stored (w, x, y, z)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_enu_flu_to_ned_frd(q_enu_flu):
    """Attitude (body FLU -> world ENU) as the MAVLink attitude (body FRD -> world NED)."""
    q = quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q_enu_flu), _Q_FLU_FROM_FRD)
    # Keep w >= 0 so the same attitude always has the same representation.
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_ned_frd_to_enu_flu(q_ned_frd):
    """Inverse of :func:`quat_enu_flu_to_ned_frd` (both fixed rotations are their own inverse)."""
    q = quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q_ned_frd), _Q_FLU_FROM_FRD)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_euler(q):
    """(roll, pitch, yaw) of a (w, x, y, z) quaternion, ZYX convention, in its own frames."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_from_yaw(yaw):
    """Level attitude with the given yaw about the world's vertical axis."""
    half = 0.5 * np.asarray(yaw, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def quat_conjugate(q):
    """Inverse rotation of a unit (w, x, y, z) quaternion."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_rotate(q, vector):
    """Rotate ``vector`` from a quaternion's body frame into its world frame (v' = q v q*)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(vector, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def world_to_body(q, vector):
    """World-frame ``vector`` expressed in the body frame of attitude ``q`` (inverse rotation)."""
    return quat_rotate(quat_conjugate(q), vector)


def heading_frame_to_ned(vector, yaw_ned):
    """MAV_FRAME_BODY_NED vector (x forward, y right, z down, levelled by heading) -> NED.

    PX4 reads SET_POSITION_TARGET_LOCAL_NED in frame 8 as the vehicle's heading frame: rotated
    about down by the current NED yaw, no roll or pitch.
    """
    v = np.asarray(vector, dtype=float)
    c, s = np.cos(yaw_ned), np.sin(yaw_ned)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


@dataclass(frozen=True)
class LocalFrame:
    """An autopilot's local NED frame: NED axes anchored at ``origin_enu`` of the world frame.

    A real PX4 anchors LOCAL_POSITION_NED at its EKF origin (where it first had a position), so
    every vehicle of a fleet reports its own local frame; GPS_GLOBAL_ORIGIN says where it is.
    Only positions shift; velocities and accelerations convert with :func:`enu_to_ned`.
    """

    origin_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World ENU position of the local frame's origin, metres."""

    def to_ned(self, position_enu):
        """World ENU position -> local NED position."""
        return enu_to_ned(np.asarray(position_enu, dtype=float) - np.asarray(self.origin_enu))

    def to_world(self, position_ned):
        """Local NED position -> world ENU position."""
        return ned_to_enu(position_ned) + np.asarray(self.origin_enu)


# --- geodetic -------------------------------------------------------------------------------

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeodeticOrigin:
    """Where the local ENU origin sits on the Earth (PX4 SITL's default home by default)."""

    lat_deg: float = 47.397742
    """Latitude of the local origin, degrees north."""
    lon_deg: float = 8.545594
    """Longitude of the local origin, degrees east."""
    alt_m: float = 488.0
    """Altitude of the local origin above mean sea level, metres."""

    def radii(self) -> tuple[float, float]:
        """Meridian and prime-vertical radii of curvature at the origin, metres."""
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - _WGS84_E2 * s * s
        meridian = _WGS84_A * (1.0 - _WGS84_E2) / d**1.5
        prime = _WGS84_A / math.sqrt(d)
        return meridian, prime


def enu_to_geodetic(origin: GeodeticOrigin, enu):
    """Local ENU metres -> (lat_deg, lon_deg, alt_m) on the tangent plane at ``origin``.

    Accurate to centimetres within a few kilometres of the origin, which is all a fleet needs.
    """
    p = np.asarray(enu, dtype=float)
    meridian, prime = origin.radii()
    lat = origin.lat_deg + np.degrees(p[..., 1] / meridian)
    lon = origin.lon_deg + np.degrees(p[..., 0] / (prime * math.cos(math.radians(origin.lat_deg))))
    alt = origin.alt_m + p[..., 2]
    return np.stack([lat, lon, alt], axis=-1)


def geodetic_to_enu(origin: GeodeticOrigin, lla):
    """Inverse of :func:`enu_to_geodetic`."""
    g = np.asarray(lla, dtype=float)
    meridian, prime = origin.radii()
    north = np.radians(g[..., 0] - origin.lat_deg) * meridian
    east = np.radians(g[..., 1] - origin.lon_deg) * prime * math.cos(math.radians(origin.lat_deg))
    up = g[..., 2] - origin.alt_m
    return np.stack([east, north, up], axis=-1)


def autopilot_local_frame(fleet: GeodeticOrigin, ekf_origin_lla, home_local_ned) -> LocalFrame:
    """An autopilot's local frame in the fleet's world frame, built from what it reports.

    Horizontal: where its EKF origin (GPS_GLOBAL_ORIGIN) sits against the fleet origin.
    Vertical: world z is height above the vehicle's own home (HOME_POSITION's local z), never
    a datum difference: PX4 SIH's home at 489.4 m against a file's 488 m must not read 1.4 m
    on the ground.
    """
    east, north, _ = geodetic_to_enu(fleet, ekf_origin_lla)
    return LocalFrame((float(east), float(north), float(home_local_ned[2])))


def home_mismatch(fleet: GeodeticOrigin, home_lla, expected_enu) -> tuple[float, float]:
    """(horizontal, vertical) metres between an autopilot's home and where the fleet file
    puts the vehicle (``expected_enu``: its ``initial`` x, y on the ground, z = 0)."""
    home = geodetic_to_enu(fleet, home_lla)
    dx, dy = float(home[0] - expected_enu[0]), float(home[1] - expected_enu[1])
    return math.hypot(dx, dy), abs(float(home[2] - expected_enu[2]))
