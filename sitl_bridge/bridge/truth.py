"""Ground truth to ``states.csv`` while the bridge runs, flushed so a killed bridge loses ≤ 1 s.

Long format, one row per served vehicle per sample, in the architecture's contract
(``t,vehicle,x,y,z,yaw,vx,vy,vz`` world ENU, SI) followed by what only the bridge knows: the
autopilot's mode and arming, the land detector, attitude, thrust (total and per motor), the
setpoint the controller was given, and the wind at the vehicle.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TextIO

import numpy as np

from companion import frames

HEADER = (
    "t,vehicle,x,y,z,yaw,vx,vy,vz,role,mode,armed,landed,roll,pitch,thrust,"
    "motor_0,motor_1,motor_2,motor_3,x_sp,y_sp,z_sp,vx_sp,vy_sp,vz_sp,"
    "ax_cmd,ay_cmd,az_cmd,yaw_sp,yaw_rate_cmd,wind_x,wind_y,wind_z,tilt"
)
FLUSH_EVERY_S = 0.5
"""Wall-clock interval between flushes (a SIGKILL loses at most this much, plus one sample)."""


def _g(values) -> str:
    return ",".join(f"{v:.6g}" for v in values)


class TruthWriter:
    """Appends samples every ``every_us`` of bridge time to ``path``."""

    def __init__(self, path: Path, every_us: int) -> None:
        self.path = path
        self.every_us = max(1, int(every_us))
        self._next_us = 0
        self._fh: TextIO | None = path.open("w", encoding="utf-8", newline="")
        self._fh.write(HEADER + "\n")
        self._flushed_at = time.monotonic()
        self.rows = 0

    def due(self, now_us: int) -> bool:
        return self._fh is not None and now_us >= self._next_us

    def record(self, now_us: int, vehicles, plant, wind: np.ndarray) -> None:
        """One sample of every vehicle (call when :meth:`due`)."""
        fh = self._fh
        if fh is None:
            return
        self._next_us += self.every_us
        if self._next_us <= now_us:
            self._next_us = now_us + self.every_us
        t = f"{now_us / 1e6:.3f}"
        pos, vel, yaw = plant.position, plant.velocity, plant.yaw
        motors, thrust, tilt, landed = plant.motor_thrusts, plant.thrust, plant.tilt, plant.landed
        euler = frames.quat_to_euler(plant.quaternion)
        for v in vehicles:
            i = v.slot
            roll, pitch = euler[i, 0], euler[i, 1]
            c = v.commander
            fh.write(
                f"{t},{v.setup.vehicle_id},{_g(pos[i])},{yaw[i]:.6g},{_g(vel[i])},{v.setup.role},"
                f"{c.nav_state.label},{int(c.armed)},{int(landed[i])},{roll:.5g},{pitch:.5g},"
                f"{thrust[i]:.5g},{_g(motors[i])},{_g(v.applied_setpoint)},{_g(wind[i])},"
                f"{tilt[i]:.5g}\n"
            )
            self.rows += 1
        self.flush_if_due()

    def flush_if_due(self) -> None:
        now = time.monotonic()
        if self._fh is not None and now - self._flushed_at >= FLUSH_EVERY_S:
            self._fh.flush()
            self._flushed_at = now

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None
