"""The emulated PX4's WIND_COV (sitl_bridge/autopilot/wind_estimate.py), as PX4 streams it.

PX4 (v1.17 dev, ``mavlink_main.cpp``) streams WIND_COV at 10 Hz on the onboard link and 0.5 Hz
on the normal one, but only while EKF2 publishes a wind estimate: for a multicopter only with
drag fusion (``EKF2_DRAG_CTRL`` 1, default 0), from the first time it is in the air, kept after
landing. Simulated time only (the in-process rig of test_autopilot_vehicle).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.config.loader import parse_fleet_config
from sitl_bridge.autopilot.streams import GCS_RATES_HZ, ONBOARD_RATES_HZ
from sitl_bridge.bridge.core import Bridge
from sitl_bridge.bridge.endpoints import resolve_endpoints
from sitl_bridge.config import ClockMode, load_simulation_config
from tests.unit.test_autopilot_vehicle import Rig, _Transport

WIND = {
    "model": "von_karman",
    "start_s": 0.0,
    "mean_speed_m_s": 1.5,
    "mean_from_deg": 225.0,  # from the south-west: blowing toward north-east
    "sigma_m_s": [0.0, 0.0, 0.0],
}


class WindRig(Rig):
    """Rig's vehicle V1 in a steady wind, drag fusion on or off."""

    def __init__(self, drag_fusion: bool):
        data = {
            "fleet": {"name": "w", "safety_distance_m": 0.2},
            "controller": {"rate_hz": 50.0},
            "mission": {
                "duration_s": 60.0,
                "segments": [{"kind": "hold", "start_s": 0.0}],
                "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
            },
            "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 1.0, 0.0, 0.0]}],
            "wind": WIND,
            "sitl": {"params": {"EKF2_DRAG_CTRL": 1 if drag_fusion else 0}},
        }
        config = parse_fleet_config(data)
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
        self.out = [[]]


def test_px4_stream_rates():
    assert ONBOARD_RATES_HZ["WIND_COV"] == 10.0
    assert GCS_RATES_HZ["WIND_COV"] == 0.5


def test_no_wind_cov_before_the_first_flight_then_the_wind_at_10_hz_kept_after_landing():
    rig = WindRig(drag_fusion=True)
    rig.run(1.2)
    assert rig.take(0, "WIND_COV") == []  # on the ground since boot: no estimate yet
    rig.command(0, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_WIND_COV)
    rig.run(0.1)
    assert rig.acks(0, mavlink.MAV_CMD_REQUEST_MESSAGE) == [mavlink.MAV_RESULT_DENIED]
    assert rig.take(0, "WIND_COV") == []
    rig.command(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.command(0, mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    rig.run(6.0)
    rig.take(0, "WIND_COV")
    rig.run(2.0)
    msgs = rig.take(0, "WIND_COV")
    assert 19 <= len(msgs) <= 21, len(msgs)  # 10 Hz over 2 s
    true_enu = rig.bridge.wind[0]
    speed = 1.5
    assert abs(np.linalg.norm(true_enu[:2]) - speed) < 1e-6
    for m in msgs[-3:]:
        assert abs(m.wind_x - true_enu[1]) < 1e-4 and abs(m.wind_y - true_enu[0]) < 1e-4  # NED
        assert m.wind_z == 0.0 and m.var_vert == 0.0 and m.var_horiz > 0.0
        assert m.wind_x > 1.0 and m.wind_y > 1.0  # from 225°: toward north-east
        assert m.horiz_accuracy == 0.0 and math.isfinite(m.wind_alt)
    assert msgs[-1].time_usec > msgs[0].time_usec
    rig.command(0, mavlink.MAV_CMD_NAV_LAND)
    rig.run(10.0)
    assert bool(rig.bridge.plant.landed[0])
    rig.take(0, "WIND_COV")
    rig.run(1.0)
    assert len(rig.take(0, "WIND_COV")) >= 9  # the EKF's wind states stay on


def test_without_drag_fusion_px4_sends_no_wind_cov():
    rig = WindRig(drag_fusion=False)
    rig.run(1.2)
    rig.command(0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.command(0, mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    rig.run(6.0)
    assert not bool(rig.bridge.plant.landed[0])
    assert rig.take(0, "WIND_COV") == []
    assert rig.take(0, "LOCAL_POSITION_NED")  # the other streams flow
