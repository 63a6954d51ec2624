"""The bridge's sockets are emptied before every tick (real UDP on loopback, simulated physics).

Regression for the realtime flyaway of issue 15: asyncio's datagram transport read one datagram
per event-loop iteration, so a bridge catching up (several ticks per iteration) fell seconds
behind its companions' setpoints and the kernel then dropped their commands.
"""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.config.loader import parse_fleet_config
from companion.link.udp import DrainingEndpoint
from sitl_bridge.bridge.core import Bridge
from sitl_bridge.bridge.endpoints import resolve_endpoints
from sitl_bridge.bridge.realtime import RealtimeStats, run_realtime
from sitl_bridge.config import ClockMode, load_simulation_config

NAN = float("nan")
ACCEL_ONLY = 3135


def _bridge() -> Bridge:
    config = parse_fleet_config(
        {
            "fleet": {"name": "udp", "safety_distance_m": 0.2},
            "controller": {"rate_hz": 50.0},
            "mission": {
                "duration_s": 60.0,
                "segments": [{"kind": "hold", "start_s": 0.0}],
                "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
            },
            "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 0.0, 0.0, 0.0]}],
        }
    )
    return Bridge(config, load_simulation_config(config), config.vehicles, ClockMode.REALTIME)


def _setpoint(codec, north: float) -> bytes:
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, ACCEL_ONLY, NAN, NAN, NAN, NAN, NAN, NAN, north, 0.0, 0.0, NAN, NAN
    )
    return msg.pack(codec)


def _open(bridge: Bridge) -> list:
    config = bridge.config
    endpoints = resolve_endpoints(config, bridge.sim.sitl, config.vehicles, gcs=False)
    return [link for link, _ in bridge.make_links(endpoints)]


@pytest.mark.parametrize("count", [1, 200])  # the kernel queues about 250
def test_a_tick_acts_on_the_newest_setpoint_however_many_are_queued(count):
    async def scenario():
        bridge = _bridge()
        (link,) = _open(bridge)
        endpoint = await DrainingEndpoint.open(link, ("127.0.0.1", 0))
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
            target = endpoint.get_extra_info("sockname")
            for k in range(count):  # the loop does not run meanwhile: all wait in the kernel
                client.sendto(_setpoint(codec, 0.01 * (k + 1)), target)
            await run_realtime(
                bridge, asyncio.Event(), bridge.tick_us, RealtimeStats(), endpoint.drain
            )
        finally:
            client.close()
            endpoint.close()
        return bridge.vehicles[0]

    v = asyncio.run(scenario())
    assert v.counters.as_dict().get("setpoints") == count
    assert v.offboard.setpoint.acceleration[1] == pytest.approx(0.01 * count)  # ENU y = north


def test_drain_stops_at_its_budget_and_the_rest_waits():
    async def scenario():
        bridge = _bridge()
        (link,) = _open(bridge)
        endpoint = await DrainingEndpoint.open(link, ("127.0.0.1", 0))
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
            for k in range(50):
                client.sendto(_setpoint(codec, float(k)), endpoint.get_extra_info("sockname"))
            first = endpoint.drain(budget=20)
            rest = endpoint.drain()
            empty = endpoint.drain()
        finally:
            client.close()
            endpoint.close()
        return first, rest, empty, len(bridge.vehicles[0].inbox)

    assert asyncio.run(scenario()) == (20, 30, 0, 50)


def test_an_occupied_port_raises_oserror_and_leaves_nothing_open():
    async def scenario():
        bridge = _bridge()
        (link,) = _open(bridge)
        holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        holder.bind(("127.0.0.1", 0))
        try:
            with pytest.raises(OSError):
                await DrainingEndpoint.open(link, holder.getsockname())
        finally:
            holder.close()

    asyncio.run(scenario())
