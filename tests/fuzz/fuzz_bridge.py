"""Fuzz the bridge's receiver: datagrams -> the vehicle link's ``datagram_received`` (pymavlink
framing, signing) -> the emulated PX4's inbox and ``EmulatedPx4.dispatch`` -> commander,
offboard, params, then physics steps; a real ``Bridge`` from a small fleet file, no sockets.

The first input byte picks the set-up (bit 0: signing key at boot). The rest are
:class:`ops.MavlinkReader` records from a ground station (sysid 255); WAIT steps the bridge.
A bug is: a handler or bridge stage raising (the bridge counts and swallows these, the harness
re-raises them); a non-finite position, velocity or parameter; with signing on, a datagram with
nothing validly signed (or allow-listed) in it changing the mode, arming, offboard setpoint,
signing key or parameters.
"""

from __future__ import annotations

import logging
import sys

import atheris

from tests.fuzz import ops, runner

with atheris.instrument_imports(include=runner.INSTRUMENTED):
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink

    from companion.config import parse_fleet_config
    from companion.link import signature
    from sitl_bridge.autopilot import receiver, signing
    from sitl_bridge.autopilot.vehicle import EmulatedPx4
    from sitl_bridge.bridge.core import Bridge
    from sitl_bridge.bridge.endpoints import resolve_endpoints
    from sitl_bridge.config import ClockMode, load_simulation_config

GCS_SYSID, GCS_COMPID = 255, 190
GCS = ("127.0.0.1", 40000)
KEY = bytes(range(32))
BOOTED_US = 1_500_000
"""The bridge starts past PX4's estimator boot second (arming is refused before it)."""
MAX_STEPS = 150
"""Bridge ticks per input at most (a tick is several ms on a loaded box)."""
TARGETS = tuple(
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    for name in (*receiver._HANDLERS, "RADIO_STATUS", "MISSION_COUNT", "MANUAL_CONTROL")
)


def _fleet(signed: bool):
    sitl = {"signing_key": KEY.hex()} if signed else {}
    data = {
        "fleet": {"name": "fuzz", "safety_distance_m": 0.2},
        "controller": {"rate_hz": 50.0},
        "mission": {
            "duration_s": 60.0,
            "segments": [{"kind": "hold", "start_s": 0.0}],
            "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
        },
        "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 1.0, 0.0, 0.0]}],
        "sitl": sitl,
    }
    config = parse_fleet_config(data)
    sim = load_simulation_config(config)
    return config, sim, resolve_endpoints(config, sim.sitl, config.vehicles, gcs=False)


SETUPS = (_fleet(False), _fleet(True))
READER = ops.MavlinkReader(TARGETS, GCS_SYSID, GCS_COMPID, KEY)


class _Transport:
    """The asyncio transport's place: counts what the link sends."""

    def __init__(self) -> None:
        self.sent = 0

    def sendto(self, data, addr) -> None:
        self.sent += 1

    def close(self) -> None:
        pass


class _Errors(logging.Handler):
    """Collects the tracebacks the bridge logs and swallows (``Bridge._guard``)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


ERRORS = _Errors()
logging.getLogger("sitl_bridge").addHandler(ERRORS)
logging.getLogger("sitl_bridge").propagate = False
_dispatch = EmulatedPx4.dispatch
_raised: list[BaseException] = []


def _loud_dispatch(v, msg, link, addr) -> None:
    try:
        _dispatch(v, msg, link, addr)
    except Exception as exc:
        _raised.append(exc)
        raise


EmulatedPx4.dispatch = _loud_dispatch  # process_inbox swallows handler errors; keep them


def _check_raised() -> None:
    if _raised:
        exc = _raised[0]
        _raised.clear()
        raise AssertionError(f"handler raised {exc!r}") from exc
    if ERRORS.records:
        record = ERRORS.records[0]
        ERRORS.records.clear()
        exc = record.exc_info[1] if record.exc_info else None
        raise AssertionError(f"bridge stage raised: {record.getMessage()}") from exc


def _observed(v) -> tuple:
    return (
        v.commander.nav_state, v.commander.armed, v.offboard.setpoint, v.signing_key,
        v.params.hash_value(),
    )  # fmt: skip


def _check_finite(bridge: Bridge) -> None:
    p = bridge.plant
    for name in ("position", "velocity"):
        values = np.asarray(getattr(p, name))
        assert np.isfinite(values).all(), f"plant {name} not finite: {values}"
    for v in bridge.vehicles:
        bad = [name for name, value in v.params.items() if not np.isfinite(value)]
        assert not bad, f"non-finite parameters {bad}"


def _reference(signed: bool) -> mavlink.MAVLink:
    ref = mavlink.MAVLink(None)
    ref.robust_parsing = True
    signature.install(ref)  # the link ends' check (pymavlink's lets a forgery block a stream)
    if signed:
        allowed = signing.message_ids(SETUPS[1][1].sitl.unsigned_allowed)
        ref.signing.secret_key = KEY
        ref.signing.timestamp = signing.signing_timestamp()
        ref.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
    return ref


def _acceptable(ref: mavlink.MAVLink, data: bytes) -> bool:
    try:
        parsed = ref.parse_buffer(data) or []
    except Exception:
        parsed = []
    ref.buf, ref.buf_index = bytearray(), 0  # the link discards a datagram's partial frame
    ref.expected_length = mavlink.HEADER_LEN_V1 + 2
    return any(m.get_type() != "BAD_DATA" for m in parsed)


def one_input(data: bytes) -> None:
    setup = data[0] if data else 0
    signed = bool(setup & 1)
    config, sim, endpoints = SETUPS[signed]
    bridge = Bridge(config, sim, config.vehicles, ClockMode.LOCKSTEP)
    bridge.now_us = BOOTED_US
    for link, _ in bridge.make_links(endpoints):
        link.connection_made(_Transport())
    v = bridge.vehicles[0]
    link = v.links[0]
    ref = _reference(signed)
    steps = 0
    for item in READER.items(data[1:], signing.signing_timestamp() + 1):
        if isinstance(item, ops.Wait):
            for _ in range(min(item.n % 32, MAX_STEPS - steps)):
                bridge.step()
                steps += 1
                _check_raised()
                _check_finite(bridge)
            continue
        before = _observed(v)
        link.datagram_received(item.data, GCS)
        bridge.serve_inboxes()
        _check_raised()
        _check_finite(bridge)
        if signed and not _acceptable(ref, item.data):
            after = _observed(v)
            changed = [k for k, (a, b) in enumerate(zip(before, after, strict=True)) if a != b]
            assert not changed, f"unacceptable {item} changed observed fields {changed}"
    if steps < MAX_STEPS:
        bridge.step()
        _check_raised()
        _check_finite(bridge)


NAN = float("nan")
ACCEL = mavlink.MAVLink_set_position_target_local_ned_message(
    0, 1, 1, 1, 3135, NAN, NAN, NAN, NAN, NAN, NAN, 0.0, 0.0, -0.5, NAN, 0.1
)


def _enc(msg, flags: int = ops.SIGN_NONE) -> bytes:
    return ops.encode_frame(TARGETS, msg, flags)


def _cmd(command: int, *params: float):
    p = [*params, *[0.0] * (7 - len(params))]
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def _flight_seeds() -> dict[str, bytes]:
    """A ground station's session: boot traffic, takeoff and land, offboard acceleration."""
    m = mavlink
    boot = b"".join(
        _enc(x)
        for x in (
            m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
            m.MAVLink_param_request_list_message(1, 1),
            m.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1),
            m.MAVLink_timesync_message(0, 123456789),
            m.MAVLink_ping_message(1000, 1, 0, 0),
            _cmd(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            _cmd(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, 20000),
        )
    )
    takeoff = (
        _enc(_cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        + _enc(_cmd(m.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7))
        + ops.encode_wait(31) * 3
        + _enc(_cmd(m.MAV_CMD_NAV_LAND, *[NAN] * 7))
        + ops.encode_wait(20)
    )
    offboard = (
        _enc(ACCEL) * 3
        + _enc(_cmd(m.MAV_CMD_DO_SET_MODE, 129, 6, 0))
        + ops.encode_wait(2)
        + _enc(_cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        + (_enc(ACCEL) + ops.encode_wait(2)) * 10
    )
    return {"boot": b"\x00" + boot, "takeoff": b"\x00" + takeoff, "offboard": b"\x00" + offboard}


def seeds() -> dict[str, bytes]:
    """A ground station's and a companion's real traffic (pymavlink-encoded)."""
    m = mavlink
    arm = _cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    params = _enc(m.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1.2, 9)) + _enc(
        m.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", 0.0, 6)
    )
    cmd_int = _enc(
        m.MAVLink_command_int_message(
            1, 1, 6, m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN, 473977420, 85455940, 10.0
        )
    )
    setup_signing = _enc(m.MAVLink_setup_signing_message(1, 1, list(KEY), 10**11))
    signed = b"".join(
        _enc(x, ops.SIGN_KEY) for x in (arm, ACCEL, _cmd(m.MAV_CMD_DO_SET_MODE, 129, 6, 0))
    )
    tx = m.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    return {
        **_flight_seeds(),
        "params": b"\x00" + params,
        "reposition": b"\x00" + _enc(arm) + cmd_int,
        "setup_signing": b"\x00" + setup_signing + params,
        "signed": b"\x01" + signed + _enc(arm) + ops.encode_wait(5),
        "raw": b"\x00" + ops.encode_raw(arm.pack(tx)) + ops.encode_wait(3),
    }


if __name__ == "__main__":
    runner.main(one_input)
    sys.exit(0)
