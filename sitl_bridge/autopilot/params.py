"""The emulated autopilot's parameters: PX4 names, types, defaults, limits, bytewise encoding.

PX4 stores INT32 and REAL32 parameters and sends both in PARAM_VALUE's float field; an INT32 is
sent *bytewise* (its four bytes reinterpreted as a float, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
BYTEWISE), not cast. Ground stations list them with PARAM_REQUEST_LIST and QGroundControl expects
the ``_HASH_CHECK`` pseudo-parameter (a hash of the whole set) first. The flight-controller gains
are the plant's own (:mod:`sitl_bridge.flight_control.params`), served under their PX4 names.

PX4 stores whatever finite value a PARAM_SET carries, outside its documented limits too, and
echoes it; only MPC_TILTMAX_AIR above 89° is clamped (and stored clamped) by its controller.
The store does the same, and the emulator *uses* each value clamped into its [minimum, maximum],
so no value can break the shared physics. Boot values from a fleet file are checked strictly.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum

from sitl_bridge.flight_control.params import PX4_PARAM_NAMES, FlightControlParams, column_to_px4
from sitl_bridge.vehicle.params import QuadrotorParams

HASH_CHECK = "_HASH_CHECK"
"""Pseudo-parameter whose INT32 value is a hash of every name and value (QGC's cache key)."""


class ParamType(IntEnum):
    """MAV_PARAM_TYPE of the two kinds PX4 stores."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter the emulator serves."""

    name: str
    """PX4 name (at most 16 characters, PARAM_VALUE.param_id)."""
    type: ParamType
    """INT32 or REAL32, as PX4 declares it."""
    default: float
    """Boot value."""
    minimum: float = -math.inf
    """PX4's metadata minimum: a boot value below it is refused, a PARAM_SET stored but used
    clamped to it."""
    maximum: float = math.inf
    """PX4's metadata maximum (same rules)."""
    flight: bool = False
    """Forwarded to the plant's flight controller (``SixDofPlant.set_flight_param``)."""


def _i(name, default, lo=-(2**31), hi=2**31 - 1) -> ParamSpec:
    return ParamSpec(name, ParamType.INT32, float(default), float(lo), float(hi))


def _f(name, default, lo=-math.inf, hi=math.inf) -> ParamSpec:
    return ParamSpec(name, ParamType.REAL32, float(default), float(lo), float(hi))


# Parameters the commander, navigator and offboard handling read, plus the identity and
# calibration values ground stations look at. Defaults are PX4's (multicopter), except
# NAV_ACC_RAD (PX4's MC airframes use 2 m) and the battery of this 60 g airframe.
_AUTOPILOT_PARAMS = (
    _i("SYS_AUTOSTART", 10040, 0, 9999999),  # sihsim_quadx
    _i("SYS_HITL", 0, -1, 2),
    _i("MAV_SYS_ID", 1, 1, 250),
    _i("MAV_COMP_ID", 1, 1, 250),
    _i("MAV_TYPE", 2, 0, 40),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
    _i("COM_OBL_RC_ACT", 0, 0, 7),
    _i("COM_RC_IN_MODE", 3, 0, 4),
    _f("COM_RC_LOSS_T", 0.5, 0.0, 35.0),
    _i("COM_DL_LOSS_T", 10, 5, 300),
    _i("NAV_DLL_ACT", 0, 0, 6),
    _i("NAV_RCL_ACT", 2, 0, 6),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0),
    _i("COM_ARM_WO_GPS", 1, 0, 2),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0),
    _f("MPC_TKO_SPEED", 1.5, 0.1, 5.0),
    _f("MPC_LAND_SPEED", 0.7, 0.3, 3.0),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0),
    _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0),
    _f("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0),
    _f("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0),
    _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0),
    _f("MPC_ACC_HOR", 3.0, 2.0, 15.0),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0),
    _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0),
    _f("RTL_DESCEND_ALT", 30.0, 2.0, 100.0),
    _i("RTL_CONE_ANG", 45, 0, 90),
    _i("CAL_GYRO0_ID", 1310988),
    _i("CAL_ACC0_ID", 1310988),
    _i("CAL_MAG0_ID", 197388),
    _i("CAL_BARO0_ID", 6620172),
    _i("SENS_BOARD_ROT", 0, -1, 40),
    _i("BAT1_N_CELLS", 1, 1, 16),
    _f("BAT1_V_CHARGED", 4.05, 3.0, 4.5),
    _f("BAT1_V_EMPTY", 3.6, 2.5, 4.0),
    _f("BAT1_CAPACITY", 300.0, -1.0, 100000.0),
    _i("EKF2_DRAG_CTRL", 0, 0, 1),  # drag fusion: the wind estimate (WIND_COV), off as in PX4
)

# Limits of the controller parameters, PX4 units (degrees for the tilt and rate limits).
_FLIGHT_LIMITS = {
    "MPC_TILTMAX_AIR": (20.0, 89.0),
    "MPC_TILTMAX_LND": (10.0, 89.0),
    "MPC_TKO_RAMP_T": (0.0, 10.0),
    "MPC_THR_HOVER": (0.1, 0.8),
    "MPC_THR_MIN": (0.05, 1.0),
    "MPC_THR_MAX": (0.0, 1.0),
    "MPC_XY_VEL_MAX": (0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0),
    "DSHOT_MIN": (0.0, 1.0),
    "MC_YAW_WEIGHT": (0.0, 1.0),
}


def param_specs(vehicle: QuadrotorParams | None = None) -> tuple[ParamSpec, ...]:
    """Every parameter served, in PARAM_REQUEST_LIST index order (names sorted, as PX4)."""
    flight = FlightControlParams().resolved(vehicle or QuadrotorParams())
    specs = list(_AUTOPILOT_PARAMS)
    for px4_name, field in PX4_PARAM_NAMES.items():
        lo, hi = _FLIGHT_LIMITS.get(px4_name, (0.0, 1e4))
        value = column_to_px4(px4_name, getattr(flight, field))
        specs.append(ParamSpec(px4_name, ParamType.REAL32, value, lo, hi, flight=True))
    return tuple(sorted(specs, key=lambda s: s.name))


KNOWN_NAMES = frozenset(s.name for s in param_specs())
"""Names a ``[sitl.params]`` table may set (checked at config load)."""


def int32_to_wire(value: int) -> float:
    """PX4's bytewise INT32 encoding: the integer's bytes read as a little-endian float."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int32(value: float) -> int:
    """Inverse of :func:`int32_to_wire`."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


class ParamError(ValueError):
    """A value the store refuses; the message goes out as a STATUSTEXT."""


PX4_CLAMPS = {"MPC_TILTMAX_AIR": (89.0, "Tilt constrained to safe value")}
"""Parameters PX4 itself clamps and stores clamped: name → (maximum, PX4's STATUSTEXT)."""


class ParamStore:
    """One vehicle's parameter values; ``on_change(spec, value)`` runs after each accepted set."""

    def __init__(
        self,
        specs: tuple[ParamSpec, ...],
        overrides: Mapping[str, float] | None = None,
        on_change: Callable[[ParamSpec, float], None] | None = None,
    ) -> None:
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._index = {name: i for i, name in enumerate(self._order)}
        self._values = {s.name: s.default for s in specs}
        self._on_change = on_change
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, name: str) -> float:
        """The value the emulator uses: the stored one clamped into the spec's limits."""
        spec = self._specs[name]
        return min(max(self._values[name], spec.minimum), spec.maximum)

    def stored(self, name: str) -> float:
        """The value as stored and served (PARAM_VALUE), possibly outside the limits."""
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index_of(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def items(self) -> Iterator[tuple[str, float]]:
        for name in self._order:
            yield name, self._values[name]

    def set(self, name: str, value: float, strict: bool = True) -> float:
        """Validate and store; returns the stored value. Raises KeyError or ParamError.

        ``strict`` (boot values) refuses a value outside the limits; otherwise (PARAM_SET) it is
        stored as PX4 stores it, except PX4's own clamps (:data:`PX4_CLAMPS`).
        """
        spec = self._specs[name]
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite")
        if spec.type is ParamType.INT32 and value != int(value):
            raise ParamError(f"{name}: integer parameter, got {value:g}")
        if strict and not spec.minimum <= value <= spec.maximum:
            raise ParamError(f"{name}: {value:g} outside [{spec.minimum:g}, {spec.maximum:g}]")
        if name in PX4_CLAMPS:
            value = min(value, PX4_CLAMPS[name][0])
        self._values[name] = value
        if self._on_change is not None:
            self._on_change(spec, self[name])
        return value

    def wire_value(self, name: str) -> float:
        """PARAM_VALUE.param_value of ``name`` (bytewise for INT32)."""
        spec = self._specs[name]
        value = self._values[name]
        return int32_to_wire(int(value)) if spec.type is ParamType.INT32 else value

    def decode_set(self, name: str, wire: float) -> float:
        """The value a PARAM_SET of the parameter's own type carries (bytewise for INT32)."""
        spec = self._specs[name]
        return float(wire_to_int32(wire)) if spec.type is ParamType.INT32 else float(wire)

    def hash_value(self) -> int:
        """CRC32 over every name and wire value in index order, as a signed 32-bit integer.

        Patterns that would read as a float NaN are avoided, so the hash survives the float
        round trip of PARAM_VALUE in any client.
        """
        crc = 0
        for name in self._order:
            crc = zlib.crc32(name.encode(), crc)
            crc = zlib.crc32(struct.pack("<f", self.wire_value(name)), crc)
        if (crc >> 23) & 0xFF == 0xFF:
            crc ^= 1 << 23
        return struct.unpack("<i", struct.pack("<I", crc))[0]
