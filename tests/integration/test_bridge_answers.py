"""The emulated PX4 answers where PX4 answers: missions, FTP, parameters, unflown setpoints.

Real ``sitl-bridge`` processes on real UDP ports; a pymavlink client for the message-level
checks and a real MAVSDK client (mavsdk 4.x, in process) for mission and geofence transfers,
which used to hang until MAVSDK's 2.5 s timeout.
"""

from __future__ import annotations

import struct
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.geofence import FenceType, GeofenceData, Point, Polygon
from mavsdk.plugins.mission import MissionItem, MissionPlan
from mavsdk.plugins.param import ParamError
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot import ftp
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

NAN = float("nan")
ANSWER_S = 2.0  # generous on the loaded box; the bridge answers within one tick


def _answer(client, kind, timeout=ANSWER_S, **match):
    def wanted(msg):
        return msg.get_type() == kind and all(getattr(msg, k) == v for k, v in match.items())

    return client.wait_for(wanted, timeout, keep=False)


def test_mission_and_ftp_requests_get_prompt_answers(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    assert client.heartbeat_state(1, 10.0) is not None
    for kind in (0, 1, 2):  # mission, fence, rally
        client.send(mavlink.MAVLink_mission_request_list_message(1, 1, kind))
        count = _answer(client, "MISSION_COUNT", mission_type=kind)
        assert count is not None and count.count == 0
    client.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 255))
    ack = _answer(client, "MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    path = b"@PARAM/param.pck"  # MAVProxy's parameter download opens this first
    header = struct.pack("<HBBBBBBI", 1, 0, ftp.OPEN_RO, len(path), 0, 0, 0, 0)
    client.send(
        mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, (header + path).ljust(251, b"\0"))
    )
    nak = _answer(client, "FILE_TRANSFER_PROTOCOL")
    assert nak is not None and ftp.nak_error(nak) == ftp.ERR_FILE_NOT_FOUND


def test_parameters_and_unflown_setpoints_are_answered(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    client = fleet.client()
    assert client.heartbeat_state(1, 10.0) is not None
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NOT_A_PARAM", -1))
    err = _answer(client, "PARAM_ERROR")
    assert err is not None and err.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert err.param_id == "NOT_A_PARAM"
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", 50.0, 9))  # max 20
    echo = _answer(client, "PARAM_VALUE", param_id="MPC_XY_CRUISE")
    assert echo is not None and echo.param_value == 50.0
    q = [1.0, 0.0, 0.0, 0.0]
    for _ in range(3):
        client.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, q, 0, 0, 0, 0.5))
        client.send(mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
    texts = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        msg = client.wait_for("STATUSTEXT", 0.5, keep=False)
        if msg is not None:
            texts.append(msg.text)
    assert sum("SET_ATTITUDE_TARGET ignored" in t for t in texts) == 1, texts
    assert sum("MANUAL_CONTROL ignored" in t for t in texts) == 1, texts
    client.send(
        mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
        )
    )
    version = _answer(client, "AUTOPILOT_VERSION")
    assert version is not None
    for cap in ("MISSION_FENCE", "FTP", "FLIGHT_TERMINATION", "SET_ATTITUDE_TARGET"):
        assert not version.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # transfers only


async def _timed(label, coro, times):
    start = time.monotonic()
    result = await coro
    times[label] = time.monotonic() - start
    return result


def _waypoint(lat, lon):
    return MissionItem(
        lat, lon, 10.0, 5.0, True, NAN, NAN, MissionItem.CameraAction.NONE, NAN, NAN, NAN, NAN,
        NAN, MissionItem.VehicleAction.NONE,
    )  # fmt: skip


async def test_mavsdk_mission_and_geofence_transfers_return_at_once(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--realtime")
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    times = {}
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{fleet.companion_ports[0]}")
        system = await mavsdk.first_autopilot(60.0)
        assert system is not None
        mission, fence, param = MissionAsync(system), GeofenceAsync(system), ParamAsync(system)
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == 2.5  # the link is up
        start = time.monotonic()
        try:
            await param.get_param_float("NOT_A_PARAM")
            raise AssertionError("an unknown parameter was read")
        except ParamError as exc:
            times["unknown param"] = time.monotonic() - start
            print("MAVSDK on an unknown parameter:", exc)
        empty = await _timed("download empty", mission.download_mission(), times)
        assert list(empty.mission_items) == []
        plan = MissionPlan([_waypoint(47.3978, 8.5456), _waypoint(47.3980, 8.5460)])
        await _timed("upload", mission.upload_mission(plan), times)
        back = await _timed("download", mission.download_mission(), times)
        assert [round(i.latitude_deg, 6) for i in back.mission_items] == [47.3978, 47.398]
        await _timed("clear", mission.clear_mission(), times)
        assert list((await mission.download_mission()).mission_items) == []
        corners = [Point(47.397, 8.545), Point(47.399, 8.545), Point(47.399, 8.547)]
        polygon = Polygon([*corners, Point(47.397, 8.547)], FenceType.INCLUSION)
        await _timed("fence upload", fence.upload_geofence(GeofenceData([polygon], [])), times)
        got = await _timed("fence download", fence.download_geofence(), times)
        assert len(got.polygons) == 1 and len(got.polygons[0].points) == 4
        await _timed("fence clear", fence.clear_geofence(), times)
    print("MAVSDK transfer times, s:", {k: round(v, 3) for k, v in times.items()})
    assert max(times.values()) < ANSWER_S, times  # MAVSDK's own timeout is 2.5 s
