"""The emulated PX4 in process: real framing and physics, no sockets, simulated time only.

A :class:`Rig` drives :class:`~sitl_bridge.bridge.core.Bridge` tick by tick; messages go in
through each link's real ``datagram_received`` and come out as the bytes the link would send,
parsed back with pymavlink. Timing here is simulated, so bounds are exact and not flaky.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.config.loader import parse_fleet_config
from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.params import ParamType
from sitl_bridge.bridge.core import Bridge
from sitl_bridge.bridge.endpoints import resolve_endpoints
from sitl_bridge.config import ClockMode, load_simulation_config

NAN = math.nan
ACCEL_ONLY = 3135
GCS = ("127.0.0.1", 40000)


class _Transport:
    """Stands in for the asyncio transport: keeps what the link sends to its fixed peer (every
    message also goes to the sender it learned, GCS here: one copy is enough)."""

    def __init__(self, peer):
        self.peer = peer
        self.sent = []

    def sendto(self, data, addr):
        if addr == self.peer:
            self.sent.append(data)

    def close(self):
        pass


def fleet(n=1, sitl=None, z0=0.0):
    vehicles = [
        {"id": f"V{k + 1}", "role": "leader", "initial": [3.0 * k, 1.0, z0, 0.0]} for k in range(n)
    ]
    data = {
        "fleet": {"name": "rig", "safety_distance_m": 0.2},
        "controller": {"rate_hz": 50.0},
        "mission": {
            "duration_s": 600.0,
            "segments": [{"kind": "hold", "start_s": 0.0}],
            "formations": [
                {"name": "f", "start_s": 0.0, "offsets": {v["id"]: [0, 0, 0] for v in vehicles}}
            ],
        },
        "vehicles": vehicles,
    }
    if sitl:
        data["sitl"] = sitl
    return parse_fleet_config(data)


class Rig:
    def __init__(self, n=1, sitl=None, z0=0.0):
        config = fleet(n, sitl, z0)
        sim = load_simulation_config(config)
        endpoints = resolve_endpoints(config, sim.sitl, config.vehicles, gcs=False)
        self.bridge = Bridge(config, sim, config.vehicles, ClockMode.REALTIME)
        self.transports = []
        for link, _ in self.bridge.make_links(endpoints):
            t = _Transport(link.peer)
            link.connection_made(t)
            self.transports.append(t)
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.out = [[] for _ in range(n)]

    def v(self, k=0):
        return self.bridge.vehicles[k]

    def send(self, k, msg):
        self.v(k).links[0].datagram_received(msg.pack(self.gcs), GCS)

    def run(self, seconds):
        for _ in range(round(seconds / self.bridge.dt)):
            self.bridge.step()
        self.collect()

    def collect(self):
        for k, t in enumerate(self.transports):
            for data in t.sent:
                self.out[k].extend(self.parser.parse_buffer(data) or [])
            t.sent.clear()

    def take(self, k, kind, match=lambda m: True):
        """Remove and return the collected messages of ``kind`` (that ``match``)."""
        self.collect()
        found = [m for m in self.out[k] if m.get_type() == kind and match(m)]
        self.out[k] = [m for m in self.out[k] if not (m.get_type() == kind and match(m))]
        return found

    def command(self, k, cmd, *params, target=None):
        p = [*params, *([0.0] * (7 - len(params)))]
        sysid = self.v(k).sysid if target is None else target
        self.send(k, mavlink.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))

    def acks(self, k, cmd):
        return [m.result for m in self.take(k, "COMMAND_ACK", lambda m: m.command == cmd)]

    def setpoint(self, k, mask=ACCEL_ONLY, values=(NAN,) * 6 + (0.0, 0.0, 0.0, NAN, NAN)):
        self.send(
            k,
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, self.v(k).sysid, 1, 1, mask, *values
            ),
        )

    def state(self, k=0):
        p = self.bridge.plant
        return np.array(p.position[k]), np.array(p.velocity[k])

    def arm_and_take_off(self, k=0, settle=6.0):
        self.run(1.2)  # past the estimator's boot second
        self.command(k, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(k, mavlink.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7))
        self.run(settle)


def test_heartbeat_identity_and_health_bits():
    rig = Rig()
    rig.run(1.2)
    hb = rig.take(0, "HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (2, 12, 1, 1)
    assert hb.custom_mode == NavState.HOLD.custom_mode and hb.base_mode == 0x1D
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    status = rig.take(0, "SYS_STATUS")[-1]
    for bit in (0x1, 0x2, 0x4, 0x20, 0x10000000):
        assert status.onboard_control_sensors_health & bit
    assert rig.take(0, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_takeoff_reaches_mis_takeoff_alt_then_holds_and_param_changes_it():
    rig = Rig()
    rig.arm_and_take_off(settle=8.0)
    pos, vel = rig.state()
    assert abs(pos[2] - 2.5) < 0.1 and np.linalg.norm(vel) < 0.1
    assert rig.v().commander.nav_state is NavState.HOLD

    low = Rig()
    low.run(0.1)
    name = b"MIS_TAKEOFF_ALT"
    low.send(0, mavlink.MAVLink_param_set_message(1, 1, name, 1.2, ParamType.REAL32))
    low.arm_and_take_off(settle=8.0)
    assert abs(low.state()[0][2] - 1.2) < 0.1


def test_hover_is_an_equilibrium():
    rig = Rig()
    rig.arm_and_take_off(settle=8.0)
    start, _ = rig.state()
    thrusts = []
    for _ in range(50):
        rig.run(0.1)
        thrusts.append(float(rig.bridge.plant.thrust[0]))
    end, vel = rig.state()
    weight = rig.bridge.plant.params.mass * rig.bridge.plant.params.gravity
    assert np.linalg.norm(end - start) < 0.03 and np.linalg.norm(vel) < 0.02
    assert abs(np.mean(thrusts) - weight) < 0.01 * weight


def test_acceleration_step_is_tracked_within_bounds():
    """+2 m/s² north: 90 % of it within 0.35 s; then 75-105 % of it while rotor drag grows with
    speed (PX4's acceleration setpoints do not compensate drag either: px4-facts' probe reached
    1.45 m/s where the ideal is 2.25)."""
    rig = Rig()
    rig.arm_and_take_off(settle=8.0)
    rig.setpoint(0)
    rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    rig.run(0.5)
    assert rig.v().commander.nav_state is NavState.OFFBOARD
    accel = []
    values = (NAN,) * 6 + (2.0, 0.0, 0.0, NAN, NAN)
    for _ in range(75):  # 1.5 s at 50 Hz, as a companion would stream
        rig.setpoint(0, values=values)
        for _ in range(2):
            rig.bridge.step()
        accel.append(float(rig.bridge.plant.acceleration[0][1]))  # ENU y = north
    accel = np.array(accel)
    t = np.arange(1, len(accel) + 1) * 0.02
    first = t[np.argmax(accel > 1.8)]
    assert first <= 0.35
    later = accel[(t > 0.5) & (t <= 1.5)]
    assert later.min() >= 1.5 and later.max() <= 2.1


def test_tilt_limit_follows_mpc_tiltmax_air():
    tilts = {}
    for limit in (45.0, 20.0):
        rig = Rig()
        rig.run(0.1)
        rig.send(
            0, mavlink.MAVLink_param_set_message(1, 1, b"MPC_TILTMAX_AIR", limit, ParamType.REAL32)
        )
        rig.arm_and_take_off(settle=8.0)
        rig.setpoint(0)
        rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
        peak = 0.0
        for _ in range(50):
            rig.setpoint(0, values=(NAN,) * 6 + (15.0, 0.0, 0.0, NAN, NAN))
            for _ in range(2):
                rig.bridge.step()
            peak = max(peak, math.degrees(float(rig.bridge.plant.tilt[0])))
        tilts[limit] = peak
    assert tilts[20.0] <= 20.0 + 2.0
    assert tilts[45.0] > 35.0


def test_land_settles_and_auto_disarms():
    rig = Rig()
    rig.arm_and_take_off(settle=8.0)
    rig.command(0, mavlink.MAV_CMD_NAV_LAND, *([NAN] * 7))
    rig.run(0.5)
    assert rig.take(0, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_LANDING
    rig.run(4.5)  # 2.5 m at 0.7 m/s is 3.6 s
    assert rig.bridge.plant.landed[0] and rig.v().commander.armed
    rig.run(2.2)  # COM_DISARM_LAND = 2 s
    pos, vel = rig.state()
    assert not rig.v().commander.armed and pos[2] < 0.01 and np.linalg.norm(vel) < 0.01
    assert rig.take(0, "HEARTBEAT")[-1].base_mode & 128 == 0


def test_do_set_mode_is_acked_twice_and_the_gate_rejects_without_setpoints():
    rig = Rig()
    rig.arm_and_take_off(settle=6.0)
    rig.take(0, "COMMAND_ACK")
    rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    rig.run(0.1)
    ok, later = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert rig.acks(0, mavlink.MAV_CMD_DO_SET_MODE) == [ok, later]
    assert any("Offboard" in m.text or "OFFBOARD" in m.text for m in rig.take(0, "STATUSTEXT"))
    rig.run(1.0)
    assert rig.take(0, "HEARTBEAT")[-1].custom_mode == NavState.HOLD.custom_mode

    rig.setpoint(0)  # one setpoint, then the switch works
    rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    rig.run(1.1)
    assert rig.acks(0, mavlink.MAV_CMD_DO_SET_MODE) == [ok, ok]
    assert rig.take(0, "HEARTBEAT")[-1].custom_mode == NavState.OFFBOARD.custom_mode


def test_offboard_loss_failsafe_timing_is_com_of_loss_t_in_sim_time():
    rig = Rig()
    rig.arm_and_take_off(settle=6.0)
    rig.setpoint(0)
    rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    for _ in range(10):
        rig.setpoint(0)
        rig.run(0.05)
    last = rig.v().offboard.received_at
    while rig.v().commander.nav_state is NavState.OFFBOARD and rig.bridge.now < last + 3:
        rig.bridge.step()
    assert rig.v().commander.nav_state is NavState.RTL
    assert 1.0 < rig.bridge.now - last <= 1.0 + 2 * rig.bridge.dt
    rig.collect()
    rig.run(1.0)
    hb = rig.take(0, "HEARTBEAT")[-1]
    assert hb.custom_mode == 0x05040000 and hb.system_status == mavlink.MAV_STATE_CRITICAL


def test_rtl_near_home_lands_there():
    rig = Rig()
    rig.arm_and_take_off(settle=6.0)
    home = rig.v().home_enu.copy()
    rig.command(0, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    rig.run(10.0)
    pos, _ = rig.state()
    assert np.linalg.norm(pos[:2] - home[:2]) < 0.1 and pos[2] < 0.01
    assert not rig.v().commander.armed


def test_setpoints_outside_offboard_only_refresh_proof_of_life():
    rig = Rig()
    rig.arm_and_take_off(settle=6.0)
    start, _ = rig.state()
    for _ in range(20):
        rig.setpoint(0, values=(NAN,) * 6 + (3.0, 0.0, 0.0, NAN, NAN))
        rig.run(0.05)
    pos, _ = rig.state()
    assert np.linalg.norm(pos - start) < 0.05
    assert rig.v().offboard_valid()


def test_commands_for_other_systems_get_no_ack_and_do_nothing():
    rig = Rig(n=2)
    rig.run(1.2)
    rig.command(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=2)  # sysid 2 via vehicle 1
    rig.run(0.2)
    assert rig.acks(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert not rig.v(0).commander.armed and not rig.v(1).commander.armed
    assert rig.v(0).counters["rx_foreign"] == 1


def test_unsupported_and_malformed_commands():
    rig = Rig()
    rig.run(1.2)
    rig.command(0, 31000)  # MAV_CMD_USER_1
    rig.command(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, NAN)
    rig.command(0, mavlink.MAV_CMD_DO_SET_MODE, 129, 42, 0)
    rig.run(0.1)
    assert rig.acks(0, 31000) == [mavlink.MAV_RESULT_UNSUPPORTED]
    assert rig.acks(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == [mavlink.MAV_RESULT_DENIED]
    assert mavlink.MAV_RESULT_DENIED in rig.acks(0, mavlink.MAV_CMD_DO_SET_MODE)
    assert not rig.v().commander.armed


def test_request_message_and_message_interval():
    rig = Rig()
    rig.run(0.1)
    rig.command(0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    rig.command(0, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
    rig.command(0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5)
    rig.run(0.1)
    version = rig.take(0, "AUTOPILOT_VERSION")
    assert version and version[0].capabilities & 0x2000  # MAVLINK2
    assert rig.acks(0, mavlink.MAV_CMD_REQUEST_MESSAGE) == [0, mavlink.MAV_RESULT_DENIED]
    assert rig.acks(0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == [0]
    rig.take(0, "HEARTBEAT")
    rig.run(1.0)
    assert 9 <= len(rig.take(0, "HEARTBEAT")) <= 11


def test_spawn_local_frame_and_global_position():
    rig = Rig(n=2)
    rig.run(0.5)
    lpn = rig.take(1, "LOCAL_POSITION_NED")[-1]
    assert abs(lpn.x) < 1e-6 and abs(lpn.y) < 1e-6  # each PX4's EKF origin is its spawn point
    origin = rig.take(1, "GPS_GLOBAL_ORIGIN")[-1]
    gpi = rig.take(1, "GLOBAL_POSITION_INT")[-1]
    assert abs(origin.latitude - gpi.lat) <= 1 and abs(origin.longitude - gpi.lon) <= 1
    first = rig.take(0, "GLOBAL_POSITION_INT")[-1]
    assert gpi.lon > first.lon  # V2 spawns 3 m east of V1


def test_fleet_local_frame_option():
    rig = Rig(n=2, sitl={"local_origin": "fleet"})
    rig.run(0.5)
    lpn = rig.take(1, "LOCAL_POSITION_NED")[-1]
    assert abs(lpn.y - 3.0) < 1e-6 and abs(lpn.x - 1.0) < 1e-6  # NED: north 1, east 3


def test_bad_bytes_are_counted_and_change_nothing():
    rig = Rig()
    rig.run(1.2)
    link = rig.v().links[0]
    good = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(rig.gcs)
    link.datagram_received(b"\x00\x01garbage" * 5, GCS)
    link.datagram_received(good[:-3], GCS)  # truncated
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF
    link.datagram_received(bytes(corrupt), GCS)  # bad CRC
    link.datagram_received(good, GCS)  # the next valid one still works
    rig.run(0.1)
    c = rig.v().counters
    assert c["rx_bad_frame"] >= 2 and c["rx_truncated"] == 1
    assert rig.acks(0, 400) == [mavlink.MAV_RESULT_ACCEPTED]


@pytest.mark.parametrize("z0", [1.0])
def test_spawned_in_the_air_boots_armed_and_holds(z0):
    rig = Rig(z0=z0)
    rig.run(2.0)
    pos, vel = rig.state()
    assert rig.v().commander.armed and abs(pos[2] - z0) < 0.05 and np.linalg.norm(vel) < 0.05


def test_timesync_and_ping_are_answered_on_the_bridge_clock():
    rig = Rig()
    rig.run(2.0)
    rig.send(0, mavlink.MAVLink_timesync_message(0, 123456789))
    rig.send(0, mavlink.MAVLink_ping_message(42, 7, 0, 0))
    rig.run(0.01)
    replies = rig.take(0, "TIMESYNC", lambda m: m.ts1 == 123456789)
    assert replies and abs(replies[0].tc1 - 2.0e9) <= 0.02e9  # our boot time, in ns
    pings = rig.take(0, "PING", lambda m: m.target_system == 255)
    assert pings and (pings[0].seq, pings[0].time_usec, pings[0].target_component) == (7, 42, 190)


def test_command_int_reposition_flies_to_the_point_in_hold():
    from companion import frames

    rig = Rig()
    rig.arm_and_take_off(settle=7.0)
    v = rig.v()
    target = np.array([2.0, 4.0, 2.5])
    lat, lon, alt = frames.enu_to_geodetic(v.geodetic, target)
    rig.send(
        0,
        mavlink.MAVLink_command_int_message(
            1, 1, 0, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN,
            round(lat * 1e7), round(lon * 1e7), alt,
        ),
    )  # fmt: skip
    rig.run(9.0)
    assert rig.acks(0, mavlink.MAV_CMD_DO_REPOSITION) == [mavlink.MAV_RESULT_ACCEPTED]
    assert v.commander.nav_state is NavState.HOLD
    assert np.linalg.norm(rig.state()[0] - target) < 0.1


def test_wind_switches_on_at_its_start_time():
    config = fleet()
    data = {
        "fleet": {"name": "w", "safety_distance_m": 0.2},
        "mission": {
            "duration_s": 5.0,
            "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
        },
        "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 0.0, 1.0]}],
        "wind": {"model": "von_karman", "start_s": 1.0, "mean_speed_m_s": 2.0},
        "link": {"start_at_s": 0.5},  # mission time 0 at bridge time 0.5: the wind at 1.5
    }
    config = parse_fleet_config(data)
    bridge = Bridge(config, load_simulation_config(config), config.vehicles, ClockMode.REALTIME)
    winds = []
    while bridge.now < 2.0:
        bridge.step(emit=False)
        winds.append((bridge.now, float(np.linalg.norm(bridge.wind[0]))))
    assert all(w == 0.0 for t, w in winds if t <= 1.5)  # start_s is mission time
    assert all(w > 0.5 for t, w in winds if t > 1.55)
