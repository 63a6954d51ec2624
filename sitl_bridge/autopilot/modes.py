"""PX4 flight modes on the wire: ``custom_mode`` layout, ``base_mode`` bits, mode requirements.

PX4 packs its mode into HEARTBEAT.custom_mode as ``(main << 16) | (sub << 24)``; DO_SET_MODE
carries the same pair as param2 (main) and param3 (sub). What each mode needs before it may run
(offboard signal, RC, a mission) and which modes forbid arming mirror PX4's mode requirements
table, reduced to the conditions this emulator can have: it has no RC and no mission store.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


@dataclass(frozen=True)
class _ModeInfo:
    main: int
    """PX4 main mode number."""
    sub: int
    """PX4 sub mode number (AUTO only; 0 otherwise)."""
    label: str
    """Name as QGroundControl and MAVSDK show it."""
    base_flags: int
    """HEARTBEAT.base_mode bits besides custom-mode-enabled and armed."""
    needs_rc: bool = False
    """Needs stick input (manual, altitude, position, acro, stabilized); never true here."""
    needs_mission: bool = False
    """Needs an uploaded mission; this emulator stores none."""
    prevents_arming: bool = False
    """PX4 refuses to arm in this mode (Land, Return)."""


_STAB = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
_MANUAL = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_AUTO = (
    mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | _STAB
)  # 4 | 8 | 16 as PX4 sets for auto and offboard modes


class NavState(Enum):
    """The modes this emulator knows, with their PX4 encoding."""

    MANUAL = _ModeInfo(MAIN_MANUAL, 0, "MANUAL", _MANUAL, needs_rc=True)
    ALTCTL = _ModeInfo(MAIN_ALTCTL, 0, "ALTCTL", _MANUAL | _STAB, needs_rc=True)
    POSCTL = _ModeInfo(MAIN_POSCTL, 0, "POSCTL", _MANUAL | _STAB, needs_rc=True)
    ACRO = _ModeInfo(MAIN_ACRO, 0, "ACRO", _MANUAL, needs_rc=True)
    STABILIZED = _ModeInfo(MAIN_STABILIZED, 0, "STABILIZED", _MANUAL | _STAB, needs_rc=True)
    OFFBOARD = _ModeInfo(MAIN_OFFBOARD, 0, "OFFBOARD", _STAB)  # observed: armed 0x91
    TAKEOFF = _ModeInfo(MAIN_AUTO, SUB_AUTO_TAKEOFF, "TAKEOFF", _AUTO)
    HOLD = _ModeInfo(MAIN_AUTO, SUB_AUTO_LOITER, "HOLD", _AUTO)
    MISSION = _ModeInfo(MAIN_AUTO, SUB_AUTO_MISSION, "MISSION", _AUTO, needs_mission=True)
    RTL = _ModeInfo(MAIN_AUTO, SUB_AUTO_RTL, "RTL", _AUTO, prevents_arming=True)
    LAND = _ModeInfo(MAIN_AUTO, SUB_AUTO_LAND, "LAND", _AUTO, prevents_arming=True)

    @property
    def info(self) -> _ModeInfo:
        return self.value

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of this mode."""
        return custom_mode(self.value.main, self.value.sub)

    @property
    def label(self) -> str:
        return self.value.label


_BY_PAIR = {(m.value.main, m.value.sub): m for m in NavState}
# PX4 accepts main modes without a sub mode (sub 0) for every non-AUTO mode; POSCTL's sub modes
# (orbit, slow) are not emulated and map to plain POSCTL.
_BY_PAIR[(MAIN_POSCTL, 1)] = NavState.POSCTL
_BY_PAIR[(MAIN_POSCTL, 2)] = NavState.POSCTL


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's custom_mode word: main mode in byte 2, sub mode in byte 3."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    """(main, sub) from a custom_mode word."""
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


def nav_state_for(main: int, sub: int) -> NavState | None:
    """The mode DO_SET_MODE(main, sub) asks for, or None when this emulator has no such mode."""
    return _BY_PAIR.get((main, sub))


def nav_state_from_custom_mode(value: int) -> NavState | None:
    return nav_state_for(*decode_custom_mode(value))


def base_mode(mode: NavState, armed: bool) -> int:
    """HEARTBEAT.base_mode: custom-mode bit always, 128 when armed, PX4's per-mode flags."""
    bits = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mode.value.base_flags
    if armed:
        bits |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return bits
