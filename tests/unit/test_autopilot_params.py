"""Parameters: PX4 types, bytewise INT32 encoding, limits, the hash, the list protocol."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.param_protocol import ParamService
from sitl_bridge.autopilot.params import (
    HASH_CHECK,
    ParamError,
    ParamStore,
    ParamType,
    int32_to_wire,
    param_specs,
    wire_to_int32,
)


def _not_nan_pattern(v: int) -> bool:
    bits = struct.unpack("<I", struct.pack("<i", v))[0]
    return (bits >> 23) & 0xFF != 0xFF  # floats with an all-ones exponent are inf/NaN


@given(st.integers(-(2**31), 2**31 - 1).filter(_not_nan_pattern))
def test_int32_bytewise_round_trip(v):
    assert wire_to_int32(int32_to_wire(v)) == v


def test_int32_is_bytewise_not_cast():
    # 1 as bytes is the smallest denormal float, not 1.0 (what a C cast would send).
    assert int32_to_wire(1) == struct.unpack("<f", b"\x01\x00\x00\x00")[0]
    assert int32_to_wire(1) != 1.0


def test_specs_are_px4_named_typed_and_sorted():
    specs = param_specs()
    names = [s.name for s in specs]
    assert names == sorted(names)
    assert all(len(n) <= 16 for n in names)
    by = {s.name: s for s in specs}
    assert by["COM_OBL_RC_ACT"].type is ParamType.INT32
    assert by["COM_OF_LOSS_T"].type is ParamType.REAL32 and by["COM_OF_LOSS_T"].default == 1.0
    assert by["MIS_TAKEOFF_ALT"].default == 2.5
    assert by["MPC_TILTMAX_AIR"].flight and math.isclose(by["MPC_TILTMAX_AIR"].default, 45.0)
    for required in ("SYS_AUTOSTART", "MAV_SYS_ID", "MAV_TYPE", "COM_RC_IN_MODE", "MPC_XY_CRUISE"):
        assert required in by


def test_boot_values_are_checked_strictly():
    store = ParamStore(param_specs())
    with pytest.raises(ParamError):
        store.set("COM_OF_LOSS_T", math.nan)
    with pytest.raises(ParamError):
        store.set("COM_OBL_RC_ACT", 9)
    with pytest.raises(ParamError):
        store.set("COM_OBL_RC_ACT", 2.5)
    with pytest.raises(KeyError):
        store.set("NOT_A_PARAM", 1)
    with pytest.raises(ParamError):
        ParamStore(param_specs(), {"MPC_XY_CRUISE": 100.0})
    assert store["COM_OBL_RC_ACT"] == 0


def test_out_of_range_set_is_stored_as_px4_and_used_clamped():
    store = ParamStore(param_specs())
    assert store.set("COM_OBL_RC_ACT", 9, strict=False) == 9
    assert store.stored("COM_OBL_RC_ACT") == 9  # served as sent
    assert store["COM_OBL_RC_ACT"] == 7  # flown within PX4's documented range
    assert wire_to_int32(store.wire_value("COM_OBL_RC_ACT")) == 9
    with pytest.raises(ParamError):
        store.set("COM_OF_LOSS_T", math.inf, strict=False)


def test_px4_clamps_tilt_above_89_degrees():
    store = ParamStore(param_specs())
    assert store.set("MPC_TILTMAX_AIR", 120.0, strict=False) == 89.0
    assert store.stored("MPC_TILTMAX_AIR") == 89.0


def test_hash_tracks_values():
    a, b = ParamStore(param_specs()), ParamStore(param_specs())
    assert a.hash_value() == b.hash_value()
    b.set("MPC_XY_CRUISE", 4.0)
    assert a.hash_value() != b.hash_value()


def test_on_change_sees_the_value_in_use():
    seen = []
    store = ParamStore(param_specs(), on_change=lambda spec, v: seen.append((spec.name, v)))
    store.set("MPC_TILTMAX_AIR", 30.0)
    store.set("MPC_TILTMAX_AIR", 10.0, strict=False)  # below PX4's minimum of 20
    with pytest.raises(ParamError):
        store.set("MPC_TILTMAX_AIR", math.nan, strict=False)
    assert seen == [("MPC_TILTMAX_AIR", 30.0), ("MPC_TILTMAX_AIR", 20.0)]


class _Sink:
    """Collects what the service sends, as the link would put it on the wire."""

    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def _service():
    store = ParamStore(param_specs())
    texts = []
    return ParamService(store, Counters(), lambda sev, t: texts.append(t)), store, texts


def test_list_sends_hash_first_then_every_index():
    service, store, _ = _service()
    link = _Sink()
    service.handle(mavlink.MAVLink_param_request_list_message(1, 1), link)
    for _ in range(20):
        service.pump()
    names = [m.param_id for m in link.sent]
    assert names[0] == HASH_CHECK
    assert sorted(m.param_index for m in link.sent[1:]) == list(range(len(store)))
    assert all(m.param_count == len(store) for m in link.sent)


def _from(msg, sysid=255, compid=190):
    """Give a hand-built message a sender, as parsing one off the wire would."""
    msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid))
    return msg


def test_set_with_wrong_type_gets_px4s_type_mismatch_error():
    service, store, _ = _service()
    link = _Sink()
    msg = mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 5.0, ParamType.REAL32)
    service.handle(_from(msg), link)
    assert store["COM_OBL_RC_ACT"] == 0
    (err,) = link.sent
    assert err.get_type() == "PARAM_ERROR" and err.error == 7  # MAV_PARAM_ERROR_TYPE_MISMATCH
    assert err.param_id == "COM_OBL_RC_ACT" and err.param_index == -1
    assert (err.target_system, err.target_component) == (255, 190)


@pytest.mark.parametrize(
    ("name", "wire_type", "error"),
    [
        (b"NOT_A_PARAM", ParamType.REAL32, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST),
        (b"MPC_XY_CRUISE", mavlink.MAV_PARAM_TYPE_UINT8, 6),  # TYPE_UNSUPPORTED
        (HASH_CHECK.encode(), ParamType.INT32, mavlink.MAV_PARAM_ERROR_READ_ONLY),
    ],
)
def test_set_refusals_are_param_errors(name, wire_type, error):
    service, _store, _ = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_param_set_message(1, 1, name, 1.0, wire_type)), link)
    assert [(m.get_type(), m.error) for m in link.sent] == [("PARAM_ERROR", error)]


def test_hash_check_set_stops_a_list_in_progress():
    service, store, _ = _service()
    link = _Sink()
    service.handle(mavlink.MAVLink_param_request_list_message(1, 1), link)
    service.pump()
    msg = mavlink.MAVLink_param_set_message(1, 1, HASH_CHECK.encode(), 0.0, ParamType.INT32)
    service.handle(_from(msg), link)
    sent = len(link.sent)
    service.pump()
    assert len(link.sent) == sent and sent < len(store)


def test_out_of_range_set_is_echoed_as_sent():
    service, store, texts = _service()
    link = _Sink()
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", 50.0, ParamType.REAL32)
    service.handle(_from(msg), link)
    (echo,) = link.sent
    assert echo.get_type() == "PARAM_VALUE" and echo.param_value == 50.0
    assert store["MPC_XY_CRUISE"] == 20.0 and not texts


def test_nonfinite_set_is_refused_with_a_statustext():
    service, store, texts = _service()
    link = _Sink()
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", math.nan, ParamType.REAL32)
    service.handle(_from(msg), link)
    assert [(m.get_type(), m.error) for m in link.sent] == [("PARAM_ERROR", 2)]
    assert store["MPC_XY_CRUISE"] == 5.0 and "MPC_XY_CRUISE" in texts[-1]


def test_tilt_above_89_is_clamped_with_px4s_statustext():
    service, _store, texts = _service()
    link = _Sink()
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MPC_TILTMAX_AIR", 95.0, ParamType.REAL32)
    service.handle(_from(msg), link)
    assert link.sent[-1].param_value == 89.0
    assert texts == ["Tilt constrained to safe value"]


@pytest.mark.parametrize("index", [-1, 9999])
def test_unknown_read_gets_does_not_exist(index):
    service, _, _ = _service()
    link = _Sink()
    read = mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE_NOPE", index)
    service.handle(_from(read), link)
    (err,) = link.sent
    assert err.get_type() == "PARAM_ERROR" and err.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert err.param_index == index
    assert err.param_id == ("NOPE_NOPE" if index < 0 else "")


def test_set_int_bytewise_then_read_by_name():
    service, store, _ = _service()
    link = _Sink()
    msg = mavlink.MAVLink_param_set_message(
        1, 1, b"COM_OBL_RC_ACT", int32_to_wire(5), ParamType.INT32
    )
    service.handle(msg, link)
    assert store["COM_OBL_RC_ACT"] == 5
    service.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1), link)
    assert link.sent[-1].param_id == "COM_OBL_RC_ACT"
    assert wire_to_int32(link.sent[-1].param_value) == 5
