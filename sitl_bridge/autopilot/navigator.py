"""The auto modes (Takeoff, Hold, Land, Return) as setpoints for the plant's cascade.

Each mode, on entry, captures what it needs from the vehicle's state and then produces, every
tick, a setpoint row (world ENU, NaN = unset) in the plant's semantics. Motion along a path
follows a trapezoidal "carrot" (speed limit, acceleration limit, slowing to stop at the goal)
with velocity feed-forward, which is how PX4's auto modes ride their trajectory generator.

* Takeoff: climb at MPC_TKO_SPEED to MIS_TAKEOFF_ALT (or the command's altitude) above home;
  done when the carrot has arrived and the vehicle is within NAV_MC_ALT_RAD (then Hold there).
* Hold: stop (braking at MPC_ACC_HOR) and keep that point and heading; DO_REPOSITION moves it.
* Land: keep the horizontal position, descend at MPC_LAND_SPEED below MPC_LAND_ALT2 and
  MPC_Z_V_AUTO_DN above MPC_LAND_ALT1 (blended between); the land detector ends it.
* Return: climb to the return altitude (RTL_RETURN_ALT, capped by the RTL_CONE_ANG cone over
  home, never below the current altitude; no climb within NAV_ACC_RAD of home), fly home at
  MPC_XY_CRUISE, then land there.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.params import ParamStore

NAV_MC_ALT_RAD = 0.8
"""PX4's altitude acceptance radius for multicopters, m."""
CLIMB_ACCEL = 3.0
"""Vertical acceleration limit of the auto trajectories, m/s²."""


class Carrot:
    """A point moving from ``start`` to ``goal`` with a trapezoidal speed profile."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, speed: float, accel: float) -> None:
        self.start = np.asarray(start, dtype=float)
        delta = np.asarray(goal, dtype=float) - self.start
        self.length = float(np.linalg.norm(delta))
        self.direction = delta / self.length if self.length > 1e-9 else np.zeros_like(delta)
        self.speed = max(speed, 1e-3)
        self.accel = max(accel, 1e-3)
        self.s = 0.0
        self.v = 0.0

    def advance(self, dt: float) -> None:
        remaining = self.length - self.s
        v_stop = math.sqrt(2.0 * self.accel * max(remaining, 0.0))
        target = min(self.speed, v_stop)
        if self.v < target:
            self.v = min(target, self.v + self.accel * dt)
        else:
            self.v = target
        self.s = min(self.length, self.s + self.v * dt)
        if self.s >= self.length:
            self.v = 0.0

    @property
    def done(self) -> bool:
        return self.s >= self.length

    @property
    def position(self) -> np.ndarray:
        return self.start + self.direction * self.s

    @property
    def velocity(self) -> np.ndarray:
        return self.direction * self.v


class Phase(Enum):
    CLIMB = "climb"
    RETURN = "return"
    LAND = "land"


def _row(pos, vel, yaw) -> np.ndarray:
    row = np.full(11, math.nan)
    row[0:3] = pos
    row[3:6] = vel
    row[9] = yaw
    return row


class Navigator:
    """Setpoints for the auto modes of one vehicle (world ENU)."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.mode: NavState | None = None
        self.phase = Phase.LAND
        self._carrot: Carrot | None = None
        self._hold = np.zeros(3)
        self._home = np.zeros(3)
        self._return_z = 0.0
        self._yaw = 0.0
        self._takeoff_alt = math.nan
        self.takeoff_complete = False

    # -- entry ----------------------------------------------------------------------------

    def enter(
        self,
        mode: NavState,
        position: np.ndarray,
        velocity: np.ndarray,
        yaw: float,
        home: np.ndarray,
        takeoff_alt: float | None = None,
    ) -> None:
        """Start ``mode`` from the vehicle's current state."""
        p = self.params
        self.mode = mode
        self._yaw = yaw
        self._home = np.asarray(home, dtype=float)
        self.takeoff_complete = False
        position = np.asarray(position, dtype=float)
        if mode is NavState.TAKEOFF:
            rel = p["MIS_TAKEOFF_ALT"] if takeoff_alt is None else takeoff_alt
            self._takeoff_alt = home[2] + rel
            goal = np.array([position[0], position[1], max(self._takeoff_alt, position[2])])
            self._carrot = Carrot(position, goal, p["MPC_TKO_SPEED"], CLIMB_ACCEL)
        elif mode is NavState.HOLD:
            self._carrot = None
            self._hold = self._stopping_point(position, velocity)
        elif mode is NavState.LAND:
            self._hold = position.copy()
        elif mode is NavState.RTL:
            self._enter_return(position, home)
        else:  # OFFBOARD before its first setpoint: hold where it is
            self._hold = position.copy()

    def hold_at(self, point: np.ndarray) -> None:
        """Hold ``point`` directly (after a takeoff: its target altitude, not where it stopped)."""
        self.mode = NavState.HOLD
        self._carrot = None
        self._hold = np.asarray(point, dtype=float).copy()

    @property
    def takeoff_altitude(self) -> float:
        """World z the current takeoff climbs to."""
        return self._takeoff_alt

    def reposition(self, position: np.ndarray, target: np.ndarray) -> None:
        """DO_REPOSITION in Hold: fly to ``target`` at MPC_XY_CRUISE, then hold it."""
        p = self.params
        self.mode = NavState.HOLD
        self._carrot = Carrot(position, target, p["MPC_XY_CRUISE"], p["MPC_ACC_HOR"])
        self._hold = np.asarray(target, dtype=float)

    def _stopping_point(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        v = np.asarray(velocity, dtype=float)
        speed = float(np.linalg.norm(v[:2]))
        stop = position.copy()
        if speed > 1e-3:
            stop[:2] += v[:2] * speed / (2.0 * self.params["MPC_ACC_HOR"])
        return stop

    def _enter_return(self, position: np.ndarray, home: np.ndarray) -> None:
        p = self.params
        distance = float(np.linalg.norm(position[:2] - self._home[:2]))
        altitude = position[2] - self._home[2]
        if distance <= p["NAV_ACC_RAD"]:
            return_alt = altitude
        else:
            cone = math.radians(p["RTL_CONE_ANG"])
            cap = distance / math.tan(cone) if 0.0 < cone < math.pi / 2 else math.inf
            return_alt = max(altitude, min(p["RTL_RETURN_ALT"], cap))
        self._return_z = self._home[2] + return_alt
        self._hold = position.copy()
        if self._return_z > position[2] + 0.1:
            self.phase = Phase.CLIMB
            goal = np.array([position[0], position[1], self._return_z])
            self._carrot = Carrot(position, goal, p["MPC_Z_V_AUTO_UP"], CLIMB_ACCEL)
        else:
            self._start_return_leg(position)

    def _start_return_leg(self, position: np.ndarray) -> None:
        p = self.params
        self.phase = Phase.RETURN
        start = np.array([position[0], position[1], self._return_z])
        goal = np.array([self._home[0], self._home[1], self._return_z])
        self._carrot = Carrot(start, goal, p["MPC_XY_CRUISE"], p["MPC_ACC_HOR"])

    # -- every tick -----------------------------------------------------------------------

    def setpoint(self, position: np.ndarray, dt: float) -> np.ndarray:
        """The setpoint row for this tick (advances the mode's trajectory by ``dt``)."""
        mode = self.mode
        if mode is NavState.TAKEOFF:
            c = self._carrot
            c.advance(dt)
            if c.done and abs(position[2] - self._takeoff_alt) < NAV_MC_ALT_RAD:
                self.takeoff_complete = True
            return _row(c.position, c.velocity, self._yaw)
        if mode is NavState.HOLD:
            if self._carrot is not None:
                self._carrot.advance(dt)
                return _row(self._carrot.position, self._carrot.velocity, self._yaw)
            return _row(self._hold, (0.0, 0.0, 0.0), self._yaw)
        if mode is NavState.LAND:
            return self._land_row(self._hold, position)
        if mode is NavState.RTL:
            return self._return_row(position, dt)
        return _row(self._hold, (0.0, 0.0, 0.0), self._yaw)

    def _land_row(self, xy: np.ndarray, position: np.ndarray) -> np.ndarray:
        p = self.params
        height = position[2] - self._home[2]
        slow, fast = p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"]
        low, high = p["MPC_LAND_ALT2"], p["MPC_LAND_ALT1"]
        if height <= low:
            speed = slow
        elif height >= high or high <= low:
            speed = fast
        else:
            speed = slow + (fast - slow) * (height - low) / (high - low)
        return _row((xy[0], xy[1], math.nan), (math.nan, math.nan, -speed), self._yaw)

    def _return_row(self, position: np.ndarray, dt: float) -> np.ndarray:
        if self.phase is Phase.LAND:
            return self._land_row(self._home, position)
        c = self._carrot
        c.advance(dt)
        if c.done:
            if self.phase is Phase.CLIMB:
                self._start_return_leg(c.position)
            else:
                self.phase = Phase.LAND  # the land row's position hold finishes the approach
        return _row(c.position, c.velocity, self._yaw)

    @property
    def landing(self) -> bool:
        """True while descending to land (EXTENDED_SYS_STATE reports LANDING)."""
        return self.mode is NavState.LAND or (
            self.mode is NavState.RTL and self.phase is Phase.LAND
        )

    @property
    def taking_off(self) -> bool:
        return self.mode is NavState.TAKEOFF and not self.takeoff_complete
