"""PX4's commander for one vehicle: arming, the user's mode intention, failsafes, system status.

Mirrors PX4's rules as far as this emulator has the conditions: a mode change is always allowed
while disarmed and only into a mode that can run while armed (OFFBOARD needs a live offboard
signal, manual modes need RC, which never exists here, MISSION needs a mission, which is never
uploaded); arming needs a mode that can run and does not prevent arming (Land and Return do);
disarming needs the vehicle landed unless forced. After a disarm the mode returns to the last
user-selected mode that allowed arming. The offboard-loss failsafe replaces the mode (not the
user's intention) with COM_OBL_RC_ACT's action, falling back to Return where the action needs RC;
it clears on a mode change or disarm. Auto-disarm: COM_DISARM_LAND after landing,
COM_DISARM_PRFLT when armed and never taken off.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.params import ParamStore

FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming past the checks."""
BOOT_S = 1.0
"""Seconds after boot during which the estimator "converges": status UNINIT, arming refused."""

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED

# COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate,
# 7 Disarm. Without RC the first three cannot run, and PX4 falls back to Return.
_OFFBOARD_LOSS_ACTION = {
    0: NavState.RTL,
    1: NavState.RTL,
    2: NavState.RTL,
    3: NavState.RTL,
    4: NavState.LAND,
    5: NavState.HOLD,
}
_ACTION_NAMES = ("Position", "Altitude", "Manual", "Return", "Land", "Hold", "Terminate", "Disarm")


@dataclass(frozen=True)
class Outcome:
    """A command's verdict: the COMMAND_ACK result and an optional STATUSTEXT."""

    result: int
    """MAV_RESULT."""
    text: str | None = None
    """Why, for the operator (sent as STATUSTEXT when not None)."""


class Commander:
    """Arming state, modes and failsafes of one vehicle; time is the bridge's, in seconds."""

    def __init__(
        self,
        params: ParamStore,
        on_mode: Callable[[NavState], None],
        on_armed: Callable[[bool], None],
        notify: Callable[[int, str], None],
        armed: bool = False,
    ) -> None:
        self.params = params
        self._on_mode = on_mode
        self._on_armed = on_armed
        self._notify = notify
        self.armed = armed
        self.user_intent = NavState.HOLD
        self.after_disarm = NavState.HOLD
        self.nav_state = NavState.HOLD
        self.failsafe: str | None = None
        self.armed_at = -math.inf
        self.taken_off = armed
        self.landed_since: float | None = None

    # -- queries --------------------------------------------------------------------------

    def system_status(self, now: float) -> int:
        if now < BOOT_S:
            return mavlink.MAV_STATE_UNINIT
        if self.failsafe is not None:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def can_run(self, mode: NavState, offboard_valid: bool) -> bool:
        info = mode.info
        if info.needs_rc or info.needs_mission:
            return False
        return offboard_valid or mode is not NavState.OFFBOARD

    def prevents_arming(self, mode: NavState, offboard_valid: bool) -> bool:
        return mode.info.prevents_arming or not self.can_run(mode, offboard_valid)

    def armable(self, now: float, offboard_valid: bool) -> bool:
        """SYS_STATUS' PREARM_CHECK: arming would pass the checks right now."""
        return now >= BOOT_S and not self.prevents_arming(self.nav_state, offboard_valid)

    # -- commands -------------------------------------------------------------------------

    def arm(self, now: float, landed: bool, offboard_valid: bool, force: bool) -> Outcome:
        if self.armed:
            return Outcome(ACCEPTED)
        if not force:
            reason = self._arming_refusal(now, landed, offboard_valid)
            if reason is not None:
                return Outcome(TEMPORARILY_REJECTED, f"Arming denied: {reason}")
        self.armed = True
        self.armed_at = now
        self.taken_off = not landed
        self.landed_since = now if landed else None
        self._on_armed(True)
        return Outcome(ACCEPTED, "Armed by external command")

    def _arming_refusal(self, now: float, landed: bool, offboard_valid: bool) -> str | None:
        mode = self.nav_state
        if now < BOOT_S:
            return "system not ready"
        if mode.info.needs_rc:
            return "no manual control stick input"
        if mode.info.needs_mission:
            return "no valid mission"
        if mode.info.prevents_arming:
            return f"not possible in {mode.label}"
        if mode is NavState.OFFBOARD and not offboard_valid:
            return "Resolve system health failures first"
        if not landed:
            return "vehicle not landed"
        return None

    def disarm(self, now: float, landed: bool, force: bool, reason: str = "external command"):
        if not self.armed:
            return Outcome(ACCEPTED)
        if not landed and not force:
            return Outcome(TEMPORARILY_REJECTED, "Disarming denied: not landed")
        self.armed = False
        self.failsafe = None
        self._on_armed(False)
        self.user_intent = self.after_disarm
        self._set_nav(self.user_intent)
        return Outcome(ACCEPTED, f"Disarmed by {reason}")

    def request_mode(self, mode: NavState, offboard_valid: bool) -> Outcome:
        """DO_SET_MODE / NAV_* as the commander decides it (its second, real ack)."""
        if self.armed and not self.can_run(mode, offboard_valid):
            return Outcome(
                TEMPORARILY_REJECTED, f"Switching to {mode.label} is currently not available"
            )
        self.user_intent = mode
        if not self.prevents_arming(mode, offboard_valid):
            self.after_disarm = mode
        self.failsafe = None
        self._set_nav(mode, force=True)
        return Outcome(ACCEPTED)

    def mode_done(self, mode: NavState) -> None:
        """The navigator finished a mode that hands over on its own (Takeoff → Hold)."""
        self.user_intent = mode
        if not self.prevents_arming(mode, True):
            self.after_disarm = mode
        self._set_nav(mode)

    # -- every tick -----------------------------------------------------------------------

    def update(self, now: float, landed: bool, offboard_valid: bool) -> None:
        """Failsafes and auto-disarm, after the physics step."""
        if not self.armed:
            return
        if self.nav_state is NavState.OFFBOARD and self.failsafe is None and not offboard_valid:
            self._offboard_lost(now, landed)
            if not self.armed:
                return
        if not landed:
            self.taken_off = True
            self.landed_since = None
            return
        if self.landed_since is None:
            self.landed_since = now
        if self.taken_off:
            limit = self.params["COM_DISARM_LAND"]
            why = "auto disarm after landing"
        else:
            limit = self.params["COM_DISARM_PRFLT"]
            why = "auto disarm: no takeoff"
        if limit >= 0.0 and now - self.landed_since >= limit:
            self.disarm(now, landed=True, force=False, reason=why)

    def _offboard_lost(self, now: float, landed: bool) -> None:
        code = int(self.params["COM_OBL_RC_ACT"])
        action = _OFFBOARD_LOSS_ACTION.get(code)
        name = _ACTION_NAMES[code] if 0 <= code < len(_ACTION_NAMES) else str(code)
        if action is None:  # Terminate / Disarm: motors off wherever the vehicle is
            self._notify(
                mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: no offboard signal, {name.lower()}"
            )
            self.disarm(now, landed, force=True, reason=f"offboard-loss failsafe ({name})")
            return
        self.failsafe = f"offboard signal lost ({name})"
        self._notify(
            mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: no offboard signal, {name} -> {action.label}"
        )
        self._set_nav(action)

    def _set_nav(self, mode: NavState, force: bool = False) -> None:
        if mode is not self.nav_state or force:
            self.nav_state = mode
            self._on_mode(mode)
