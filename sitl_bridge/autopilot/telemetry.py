"""Telemetry messages built from the plant's ground truth, as PX4's estimator would report it.

:class:`Snapshot` converts the whole fleet's state to MAVLink's frames once per emission (NED,
FRD, geodetic, all through :mod:`companion.frames`); the builders then fill one message for one
vehicle. The "estimate" is the truth: no sensor noise or estimator lag is emulated.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from sitl_bridge.autopilot import modes
from sitl_bridge.autopilot.snapshot import Snapshot
from sitl_bridge.autopilot.wind_estimate import CONVERGED_VARIANCE

if TYPE_CHECKING:
    from sitl_bridge.autopilot.view import AutopilotView

_NAN_COV = [math.nan] + [0.0] * 20

# SYS_STATUS sensor bits PX4 reports for a healthy multicopter (MAV_SYS_STATUS_SENSOR_*).
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
EXTENSION_USED = mavlink.MAV_SYS_STATUS_EXTENSION_USED


def _ms(now_us: int) -> int:
    return (now_us // 1000) & 0xFFFFFFFF


def _deg7(value: float) -> int:
    return round(value * 1e7)


def _mm(value: float) -> int:
    return round(value * 1000.0)


def heartbeat(v: AutopilotView, s: Snapshot, i: int):
    c = v.commander
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        modes.base_mode(c.nav_state, c.armed),
        c.nav_state.custom_mode,
        c.system_status(s.now_us / 1e6),
        3,
    )


def sys_status(v: AutopilotView, s: Snapshot, i: int):
    health = SENSORS
    if v.commander.armable(s.now_us / 1e6, v.offboard_valid(s.now_us / 1e6)):
        health |= PREARM
    present = SENSORS | PREARM | EXTENSION_USED
    return mavlink.MAVLink_sys_status_message(
        present, present, health | EXTENSION_USED, 200, v.battery.voltage_mv, v.battery.current_ca,
        v.battery.remaining, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def extended_sys_state(v: AutopilotView, s: Snapshot, i: int):
    return mavlink.MAVLink_extended_sys_state_message(0, v.landed_state(bool(s.landed[i])))


def attitude(v: AutopilotView, s: Snapshot, i: int):
    r, p, y = s.euler[i]
    wx, wy, wz = s.rates_frd[i]
    return mavlink.MAVLink_attitude_message(_ms(v.boot_us(s.now_us)), r, p, y, wx, wy, wz)


def attitude_quaternion(v: AutopilotView, s: Snapshot, i: int):
    q = s.q_ned[i]
    wx, wy, wz = s.rates_frd[i]
    return mavlink.MAVLink_attitude_quaternion_message(
        _ms(v.boot_us(s.now_us)), q[0], q[1], q[2], q[3], wx, wy, wz, [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(v: AutopilotView, s: Snapshot, i: int):
    x, y, z = s.pos_ned[i]
    vx, vy, vz = s.vel_ned[i]
    return mavlink.MAVLink_local_position_ned_message(_ms(v.boot_us(s.now_us)), x, y, z, vx, vy, vz)


def odometry(v: AutopilotView, s: Snapshot, i: int):
    x, y, z = s.pos_ned[i]
    vx, vy, vz = s.vel_body[i]
    wx, wy, wz = s.rates_frd[i]
    return mavlink.MAVLink_odometry_message(
        v.boot_us(s.now_us), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, x, y, z,
        list(s.q_ned[i]), vx, vy, vz, wx, wy, wz, _NAN_COV, _NAN_COV, 0,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
    )  # fmt: skip


def global_position_int(v: AutopilotView, s: Snapshot, i: int):
    lat, lon, alt = s.lla[i]
    alt += v.alt_lift
    vn, ve, vd = s.vel_ned[i]
    t_ms, rel = _ms(v.boot_us(s.now_us)), s.pos_enu[i, 2] - v.home_enu[2]
    return mavlink.MAVLink_global_position_int_message(
        t_ms, _deg7(lat), _deg7(lon), _mm(alt), _mm(rel),
        round(vn * 100), round(ve * 100), round(vd * 100),
        round(s.heading_deg[i] * 100) % 36000,
    )  # fmt: skip


def gps_raw_int(v: AutopilotView, s: Snapshot, i: int):
    lat, lon, alt = s.lla[i]
    alt += v.alt_lift
    return mavlink.MAVLink_gps_raw_int_message(
        v.boot_us(s.now_us), mavlink.GPS_FIX_TYPE_3D_FIX, _deg7(lat), _deg7(lon), _mm(alt), 80, 120,
        round(s.ground_speed[i] * 100), round(s.course_deg[i] * 100) % 36000, 12,
        _mm(alt), 500, 800, 200, 0, 0,
    )  # fmt: skip


def gps_global_origin(v: AutopilotView, s: Snapshot, i: int):
    lat, lon, alt = v.origin_lla
    return mavlink.MAVLink_gps_global_origin_message(
        _deg7(lat), _deg7(lon), _mm(alt), v.boot_us(s.now_us)
    )


def home_position(v: AutopilotView, s: Snapshot, i: int):
    lat, lon, alt = frames.enu_to_geodetic(v.geodetic, v.home_enu)
    x, y, z = v.local.to_ned(v.home_enu)
    return mavlink.MAVLink_home_position_message(
        _deg7(lat),
        _deg7(lon),
        _mm(alt),
        x,
        y,
        z,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        v.boot_us(s.now_us),
    )


def altitude(v: AutopilotView, s: Snapshot, i: int):
    amsl = s.lla[i, 2] + v.alt_lift
    t_us, rel = v.boot_us(s.now_us), s.pos_enu[i, 2] - v.home_enu[2]
    return mavlink.MAVLink_altitude_message(
        t_us, amsl, amsl, -s.pos_ned[i, 2], rel, math.nan,
        s.pos_enu[i, 2],
    )  # fmt: skip


def vfr_hud(v: AutopilotView, s: Snapshot, i: int):
    return mavlink.MAVLink_vfr_hud_message(
        s.air_speed[i], s.ground_speed[i], int(s.heading_deg[i]) % 360,
        round(min(max(s.throttle[i], 0.0), 1.0) * 100), s.lla[i, 2] + v.alt_lift, -s.vel_ned[i, 2],
    )  # fmt: skip


def highres_imu(v: AutopilotView, s: Snapshot, i: int):
    ax, ay, az = s.accel_body[i]
    wx, wy, wz = s.rates_frd[i]
    mx, my, mz = s.mag_body[i]
    alt = s.lla[i, 2]
    pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return mavlink.MAVLink_highres_imu_message(
        v.boot_us(s.now_us), ax, ay, az, wx, wy, wz, mx, my, mz, pressure, 0.0, alt, 25.0, 0x1FFF, 0
    )


def estimator_status(v: AutopilotView, s: Snapshot, i: int):
    flags = 0x3FF  # attitude, velocities, positions (rel/abs, horizontal/vertical), predictions
    return mavlink.MAVLink_estimator_status_message(
        v.boot_us(s.now_us), flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.3, 0.5
    )


def battery_status(v: AutopilotView, s: Snapshot, i: int):
    b = v.battery
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
        [b.voltage_mv] + [65535] * 9, b.current_ca, -1, -1, b.remaining, 0,
        mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0,
    )  # fmt: skip


def position_target_local_ned(v: AutopilotView, s: Snapshot, i: int):
    sp = v.applied_setpoint
    pos = v.local.to_ned(sp[0:3])
    vel = frames.enu_to_ned(sp[3:6])
    acc = frames.enu_to_ned(sp[6:9])
    yaw = frames.yaw_enu_to_ned(sp[9]) if math.isfinite(sp[9]) else math.nan
    yaw_rate = -sp[10]
    values = np.concatenate([pos, vel, acc, [yaw, yaw_rate]])
    mask = 0
    for k, bit in enumerate((1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048)):
        if not math.isfinite(values[k]):
            mask |= bit
    return mavlink.MAVLink_position_target_local_ned_message(
        _ms(v.boot_us(s.now_us)), 1, mask, *(float(x) for x in values)
    )


def system_time(v: AutopilotView, s: Snapshot, i: int):
    return mavlink.MAVLink_system_time_message(
        v.clock.unix_usec(s.now_us), _ms(v.boot_us(s.now_us))
    )


def timesync(v: AutopilotView, s: Snapshot, i: int):
    return mavlink.MAVLink_timesync_message(0, v.boot_us(s.now_us) * 1000)


def ping(v: AutopilotView, s: Snapshot, i: int):
    v.ping_seq = (v.ping_seq + 1) & 0xFFFFFFFF
    return mavlink.MAVLink_ping_message(v.boot_us(s.now_us), v.ping_seq, 0, 0)


def autopilot_version(v: AutopilotView, s: Snapshot, i: int):
    # Only what is emulated: the mission transfer in both encodings (MAVSDK refuses to transfer
    # without MISSION_INT; missions are stored, never flown), not FENCE/RALLY (nothing enforced),
    # FTP (every request is NAKed), SET_ATTITUDE_TARGET or FLIGHT_TERMINATION.
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    version = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0, release
    uid = 0x5146_0000_0000_0000 | v.sysid
    return mavlink.MAVLink_autopilot_version_message(
        caps, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x3185, 0x0011, uid, [0] * 18
    )


def wind_cov(v: AutopilotView, s: Snapshot, i: int):
    """WIND_COV, or None while PX4 would publish no wind (nothing is sent)."""
    if not v.wind_estimate.active:
        return None
    north, east, _ = frames.enu_to_ned(s.wind_enu[i])
    return mavlink.MAVLink_wind_cov_message(
        v.boot_us(s.now_us), float(north), float(east), 0.0, CONVERGED_VARIANCE, 0.0,
        float(s.lla[i, 2] + v.alt_lift), 0.0, 0.0,
    )  # fmt: skip


BUILDERS = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "ODOMETRY": odometry,
    "GLOBAL_POSITION_INT": global_position_int,
    "GPS_RAW_INT": gps_raw_int,
    "GPS_GLOBAL_ORIGIN": gps_global_origin,
    "HOME_POSITION": home_position,
    "ALTITUDE": altitude,
    "VFR_HUD": vfr_hud,
    "HIGHRES_IMU": highres_imu,
    "ESTIMATOR_STATUS": estimator_status,
    "BATTERY_STATUS": battery_status,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned,
    "SYSTEM_TIME": system_time,
    "TIMESYNC": timesync,
    "PING": ping,
    "WIND_COV": wind_cov,
    "AUTOPILOT_VERSION": autopilot_version,
}
"""Message name → builder; REQUEST_MESSAGE can ask for any of these. A builder returns None
when PX4 would have nothing to send (WIND_COV without a wind estimate)."""

STREAMABLE = frozenset(BUILDERS) - {"AUTOPILOT_VERSION"}
"""What SET_MESSAGE_INTERVAL may schedule."""

BY_ID = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in BUILDERS}
"""MAVLink message id → name, for REQUEST_MESSAGE and SET_MESSAGE_INTERVAL."""
