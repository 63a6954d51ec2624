"""Fuzz the companion's MAVLink receive path: datagrams -> the real ``UdpTransport`` inbox ->
pymavlink parse (signing on or off) -> ``Px4Autopilot.receive`` (its ``_handle`` and
``_update_state``), on one event loop, no socket.

The first input byte picks the set-up (bit 0: signing on; bit 1: local frame learnt from
GPS_GLOBAL_ORIGIN instead of known). The rest are :class:`ops.MavlinkReader` records.
A bug is: the receive task raising; a non-finite position, velocity, yaw or yaw rate in the
state the control law reads; a message from another system, or (signing on) one unsigned or
signed with another key and not on the unsigned allow-list, changing telemetry or state.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import sys

import atheris

from tests.fuzz import ops, runner

with atheris.instrument_imports(include=runner.INSTRUMENTED):
    from pymavlink.dialects.v20 import common as mavlink

    from companion import frames
    from companion.link import connection, signature
    from companion.link.connection import MavlinkConnection
    from companion.link.px4 import Px4Autopilot
    from companion.link.transport import UdpTransport
    from companion.link.url import parse_link_url

SYSID, COMPID = 1, 1
KEY = bytes(range(32))
AUTOPILOT = ("127.0.0.1", 14580)
STRANGER = ("127.0.0.1", 40000)
TARGETS = tuple(
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "SYS_STATUS",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "COMMAND_ACK",
        "PARAM_VALUE",
        "STATUSTEXT",
        "TIMESYNC",
        "RADIO_STATUS",
    )
)
READER = ops.MavlinkReader(TARGETS, SYSID, COMPID, KEY)
LOOP = asyncio.new_event_loop()


def _observed(ap: Px4Autopilot) -> tuple:
    t = ap.telemetry
    return (
        t.heartbeat, t.local_position, t.attitude, t.extended_state, t.sys_status, t.home,
        t.gps_origin, ap.state, ap.local_frame,
    )  # fmt: skip


def _check_state(ap: Px4Autopilot) -> None:
    s = ap.state
    if s is None:
        return
    values = [*s.position, *s.velocity, s.yaw, s.yaw_rate]
    assert all(math.isfinite(float(v)) for v in values), f"non-finite state {s}"


def _reference(signing: bool, timestamp: int) -> mavlink.MAVLink:
    """An independent pymavlink parser set up as the link should be: the oracle of what may be
    accepted (it sees the same bytes, so its signing stream state evolves the same way)."""
    ref = mavlink.MAVLink(None)
    ref.robust_parsing = True
    signature.install(ref)  # the link ends' check (pymavlink's lets a forgery block a stream)
    if signing:
        ref.signing.secret_key = KEY
        ref.signing.timestamp = timestamp
        ref.signing.allow_unsigned_callback = lambda _mav, msg_id: (
            msg_id in connection.UNSIGNED_ALLOWED
        )
    return ref


def _acceptable(ref: mavlink.MAVLink, data: bytes) -> bool:
    """Whether ``data`` holds any message our autopilot could have sent (own system id, and
    with signing on: validly signed or on the unsigned allow-list)."""
    try:
        parsed = ref.parse_buffer(data) or []
    except Exception:
        parsed = None
    if ref.buf_len() > 0 or parsed is None:  # UDP keeps frames whole: a cut one never joins
        ref.buf, ref.buf_index = bytearray(), 0  # the next datagram (the link's rule too)
        ref.expected_length = mavlink.HEADER_LEN_V1 + 2
    if parsed is None:
        return False
    return any(m.get_type() != "BAD_DATA" and m.get_srcSystem() == SYSID for m in parsed)


async def _settle(task: asyncio.Task) -> None:
    for _ in range(8):
        await asyncio.sleep(0)
    if task.done():
        task.result()  # re-raises what the receive loop raised
        raise AssertionError("the receive loop ended")


async def run(data: bytes) -> None:
    setup = data[0] if data else 0
    signing = bool(setup & 1)
    link = MavlinkConnection(
        parse_link_url("udpin://0.0.0.0:14540"), SYSID, signing_key=KEY if signing else None
    )
    transport = UdpTransport(link.url)
    link._transport = transport
    frame = None if setup & 2 else frames.LocalFrame((0.0, 0.0, 0.0))
    ap = Px4Autopilot(link, SYSID, local_frame=frame)
    task = asyncio.ensure_future(ap.receive())
    try:
        stamp = link.codec.signing.timestamp + 1 if signing else 1
        ref = _reference(signing, link.codec.signing.timestamp)
        for item in READER.items(data[1:], stamp):
            if isinstance(item, ops.Wait):
                continue
            before = _observed(ap)
            addr = STRANGER if item.foreign else AUTOPILOT
            transport.datagram_received(item.data, addr)
            await _settle(task)
            _check_state(ap)
            if not _acceptable(ref, item.data):
                after = _observed(ap)
                changed = [
                    k for k, (a, b) in enumerate(zip(before, after, strict=True)) if a is not b
                ]
                assert not changed, f"unacceptable {item} changed observed fields {changed}"
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def one_input(data: bytes) -> None:
    LOOP.run_until_complete(run(data))


def seeds() -> dict[str, bytes]:
    """A PX4's real stream (pymavlink-encoded): boot, offboard, telemetry, acks, params."""
    m = mavlink
    custom = (6 << 16) | 0  # OFFBOARD
    msgs = [
        m.MAVLink_heartbeat_message(2, 12, 0x9D, custom, m.MAV_STATE_ACTIVE, 3),
        m.MAVLink_gps_global_origin_message(473977420, 85455940, 488000, 0),
        m.MAVLink_home_position_message(
            473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
        ),
        m.MAVLink_attitude_message(1000, 0.01, -0.02, 0.5, 0.0, 0.0, 0.1),
        m.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -2.5, 0.1, 0.0, 0.0),
        m.MAVLink_extended_sys_state_message(0, m.MAV_LANDED_STATE_IN_AIR),
        m.MAVLink_sys_status_message(0x2F, 0x2F, 0x2F, 500, 12000, 150, 90, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_ack_message(m.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191),
        m.MAVLink_param_value_message(b"COM_OBL_RC_ACT", 0.0, m.MAV_PARAM_TYPE_INT32, 500, 3),
        m.MAVLink_statustext_message(4, b"Offboard: setpoints lost", 0, 0),
        m.MAVLink_local_position_ned_message(1020, 1.0, 2.1, -2.5, 0.1, 0.0, 0.0),
    ]
    stream = b"".join(ops.encode_frame(TARGETS, msg) for msg in msgs)
    signed = b"".join(ops.encode_frame(TARGETS, msg, ops.SIGN_KEY) for msg in msgs)
    tx = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
    raw = b"".join(ops.encode_raw(msg.pack(tx)) for msg in msgs)
    tx.signing.secret_key, tx.signing.sign_outgoing = KEY, True
    tx.signing.timestamp = 10**12
    raw_signed = b"".join(ops.encode_raw(msg.pack(tx)) for msg in msgs)
    forged = ops.encode_frame(TARGETS, msgs[4], ops.SIGN_WRONG) + ops.encode_frame(
        TARGETS, msgs[4], ops.FOREIGN_SYSTEM
    )
    return {
        "stream": b"\x00" + stream,
        "stream_learn_frame": b"\x02" + stream,
        "signed": b"\x01" + signed,
        "raw": b"\x00" + raw,
        "raw_signed": b"\x01" + raw_signed,
        "forged": b"\x01" + signed[: len(signed) // 2] + forged,
    }


if __name__ == "__main__":
    runner.main(one_input)
    sys.exit(0)
