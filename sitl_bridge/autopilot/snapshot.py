"""The fleet's state in MAVLink frames at one instant: what every telemetry builder reads.

Computed once per bridge step for all plant rows (arrays over rows), so each message built from
it is a lookup, not a conversion.
"""

from __future__ import annotations

import numpy as np

from companion import frames

GRAVITY = 9.81
# Earth's field near PX4's default home (Zurich), NED, gauss.
_MAG_NED = np.array([0.216, 0.006, 0.423])


class Snapshot:
    """The fleet's state in MAVLink frames at one instant (arrays over plant rows)."""

    def __init__(self, plant, wind: np.ndarray, origins_enu: np.ndarray, geodetic, now_us: int):
        self.now_us = now_us
        self.pos_enu = np.array(plant.position)
        self.vel_enu = np.array(plant.velocity)
        q_enu = np.array(plant.quaternion)
        self.q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
        self.euler = frames.quat_to_euler(self.q_ned)
        self.rates_frd = frames.body_flu_to_frd(np.array(plant.body_rates))
        self.pos_ned = frames.enu_to_ned(self.pos_enu - origins_enu)
        self.vel_ned = frames.enu_to_ned(self.vel_enu)
        self.vel_body = frames.body_flu_to_frd(frames.world_to_body(q_enu, self.vel_enu))
        specific = np.array(plant.acceleration) + np.array([0.0, 0.0, GRAVITY])
        self.accel_body = frames.body_flu_to_frd(frames.world_to_body(q_enu, specific))
        self.mag_body = frames.world_to_body(
            self.q_ned, np.broadcast_to(_MAG_NED, q_enu[:, 1:].shape)
        )
        self.lla = frames.enu_to_geodetic(geodetic, self.pos_enu)
        self.wind_enu = np.array(wind, dtype=float)
        """The wind at each vehicle (ENU, m/s): what WIND_COV reports."""
        self.air_speed = np.linalg.norm(self.vel_enu - self.wind_enu, axis=1)
        self.ground_speed = np.linalg.norm(self.vel_enu[:, :2], axis=1)
        self.heading_deg = np.degrees(np.mod(self.euler[:, 2], 2.0 * np.pi))
        self.course_deg = np.degrees(
            np.mod(np.arctan2(self.vel_ned[:, 1], self.vel_ned[:, 0]), 2 * np.pi)
        )
        self.throttle = np.array(plant.thrust) / (4.0 * plant.params.max_motor_thrust)
        self.landed = np.array(plant.landed)
