"""Inputs the fuzzers of tests/fuzz/ crashed the code with, as plain tests of the fixed
behaviour (the crash inputs themselves are ``tests/fuzz/corpus/*/regress-*``; docs/fuzzing.md).
"""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.bus.messages import CommandError, parse_command
from companion.link.connection import MavlinkConnection
from companion.link.px4 import Px4Autopilot
from companion.link.transport import UdpTransport
from companion.link.url import parse_link_url

AUTOPILOT = ("127.0.0.1", 14580)


async def _autopilot_fed(messages) -> Px4Autopilot:
    """A Px4Autopilot whose link's real UDP transport received ``messages`` (no socket)."""
    link = MavlinkConnection(parse_link_url("udpin://0.0.0.0:14540"), 1)
    transport = UdpTransport(link.url)
    link._transport = transport
    ap = Px4Autopilot(link, 1, local_frame=frames.LocalFrame((0.0, 0.0, 0.0)))
    task = asyncio.ensure_future(ap.receive())
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        for msg in messages:
            transport.datagram_received(msg.pack(tx), AUTOPILOT)
            for _ in range(8):
                await asyncio.sleep(0)
        assert not task.done()
    finally:
        task.cancel()
    return ap


async def test_attitude_with_nan_rates_leaves_the_state_finite():
    """fuzz_mavlink: an ATTITUDE with NaN yawspeed made the state's yaw rate NaN, which the
    control law and the mesh would then have flown on. The last good attitude is kept."""
    good = mavlink.MAVLink_attitude_message(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.2)
    ap = await _autopilot_fed(
        [
            good,
            mavlink.MAVLink_attitude_message(1010, 0.0, 0.0, 0.5, 0.0, 0.0, math.nan),
            mavlink.MAVLink_attitude_message(1015, math.inf, 0.0, math.nan, 0.0, 0.0, 0.0),
            mavlink.MAVLink_local_position_ned_message(1020, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        ]
    )
    state = ap.state
    assert state is not None and state.time_boot_ms == 1020
    assert math.isfinite(state.yaw) and math.isfinite(state.yaw_rate)
    assert state.yaw_rate == pytest.approx(-0.2)
    assert state.yaw == pytest.approx(frames.yaw_ned_to_enu(0.5))


@pytest.mark.parametrize("key", ["at_unix", "at_s"])
def test_a_time_beyond_any_float_is_a_one_line_command_error(key):
    """fuzz_command: a JSON integer too large for a float raised OverflowError from
    math.isfinite, which the bus does not catch."""
    kind = "start" if key == "at_unix" else "formation"
    body = f'{{"command": "{kind}", "formation": "ring", "{key}": {"9" * 400}, "id": 3}}'
    if kind == "start":
        body = body.replace('"formation": "ring", ', "")
    with pytest.raises(CommandError) as err:
        parse_command(body.encode(), formations=("ring",), fleet_wide=False, received_unix=1e9)
    assert str(err.value) == f"{key}: expected a number of seconds, got a number"
    assert err.value.id == 3


def test_a_large_but_finite_integer_time_is_still_range_checked():
    payload = json.dumps({"command": "formation", "formation": "ring", "at_s": 10**300}).encode()
    with pytest.raises(CommandError, match=r"at_s: .* is out of range"):
        parse_command(payload, formations=("ring",), fleet_wide=False, received_unix=1e9)
