"""A real MAVSDK client (mavsdk 4.x, the native binding) flies a ``sitl-bridge`` process.

mavsdk 4.x is no longer the gRPC wrapper: there is no ``mavsdk_server`` and no gRPC port to
collide on; ``Mavsdk(Configuration)`` runs the C++ library in this process, and each plugin
wraps a system (``TelemetryAsync(system)``...). The first test uses PX4's default ports exactly
as a user would (``udpin://0.0.0.0:14540``), under a machine-wide lock; the second shows the
same on ports from the fleet file. Timeouts are generous: the box is shared and loaded.
"""

from __future__ import annotations

import asyncio
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import AccelerationNed, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import default_px4_ports, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges


async def _until(probe, timeout: float, every: float = 0.2):
    """Await ``probe()`` until it returns something truthy; fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = await probe()
        if value:
            return value
        await asyncio.sleep(every)
    raise AssertionError(f"condition not met within {timeout:g} s")


async def _connect(mavsdk: Mavsdk, port: int):
    await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await mavsdk.first_autopilot(60.0)
    assert system is not None, "no autopilot heartbeat"
    return system


async def _healthy_and_airborne(system):
    tel, action = TelemetryAsync(system), ActionAsync(system)

    async def ready():  # health_all_ok leaves out is_armable (false while PX4 boots)
        return await tel.health_all_ok() and (await tel.health()).is_armable

    await _until(ready, 60.0)
    health = await tel.health()
    assert health.is_local_position_ok and health.is_global_position_ok
    assert health.is_home_position_ok and health.is_armable
    await action.arm()
    await _until(tel.armed, 10.0)
    await action.takeoff()

    async def at_takeoff_altitude():
        pv = await tel.position_velocity_ned()
        return pv.position.down_m < -2.2 and await tel.flight_mode() == FlightMode.HOLD

    await _until(at_takeoff_altitude, 40.0)
    assert await tel.in_air()
    return tel, action


async def _land(tel, action):
    await action.land()

    async def down_and_disarmed():
        return not await tel.in_air() and not await tel.armed()

    await _until(down_and_disarmed, 60.0)
    pv = await tel.position_velocity_ned()
    assert pv.position.down_m > -0.05


async def test_mavsdk_flies_acceleration_offboard_on_px4_default_ports(tmp_path, bridges):
    with default_px4_ports():
        fleet = write_fleet(tmp_path, default_ports=True)
        bridges(fleet, "--realtime")
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            system = await _connect(mavsdk, 14540)
            param = ParamAsync(system)
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == 2.5
            assert await param.get_param_int("COM_OBL_RC_ACT") == 0  # bytewise INT32 decoded
            await param.set_param_int("COM_OBL_RC_ACT", 5)
            assert await param.get_param_int("COM_OBL_RC_ACT") == 5

            tel, action = await _healthy_and_airborne(system)
            offboard = OffboardAsync(system)
            start = (await tel.position_velocity_ned()).position
            await offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
            await offboard.start()

            async def offboard_mode():
                return await tel.flight_mode() == FlightMode.OFFBOARD

            await _until(offboard_mode, 10.0)
            peak = 0.0
            for k in range(60):  # 3 s at 20 Hz: +1.5 m/s² north for 1.5 s, then -1.5 m/s²
                north = 1.5 if k < 30 else -1.5
                await offboard.set_acceleration_ned(AccelerationNed(north, 0.0, 0.0))
                pv = await tel.position_velocity_ned()
                peak = max(peak, pv.velocity.north_m_s)
                await asyncio.sleep(0.05)
            moved = (await tel.position_velocity_ned()).position.north_m - start.north_m
            assert peak > 0.8, f"peak north speed {peak:.2f} m/s"
            assert moved > 0.8, f"moved {moved:.2f} m north"
            await offboard.stop()
            await _until(lambda: _is(tel, FlightMode.HOLD), 10.0)
            await _land(tel, action)


async def _is(tel, mode):
    return await tel.flight_mode() == mode


async def test_mavsdk_flies_velocity_offboard(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        system = await _connect(mavsdk, fleet.companion_ports[0])
        tel, action = await _healthy_and_airborne(system)
        offboard = OffboardAsync(system)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await _until(lambda: _is(tel, FlightMode.OFFBOARD), 10.0)
        start = (await tel.position_velocity_ned()).position
        speeds = []
        for _ in range(60):  # 3 s of 1 m/s east
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))
            speeds.append((await tel.position_velocity_ned()).velocity.east_m_s)
            await asyncio.sleep(0.05)
        end = (await tel.position_velocity_ned()).position
        settled = speeds[-20:]  # the last second
        assert abs(sum(settled) / len(settled) - 1.0) < 0.15, settled
        assert 1.5 < end.east_m - start.east_m < 4.0
        assert abs(end.down_m - start.down_m) < 0.3  # velocity setpoints hold height (vz = 0)
        await offboard.stop()
        await _until(lambda: _is(tel, FlightMode.HOLD), 10.0)
        await _land(tel, action)
