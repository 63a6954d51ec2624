"""The DONE bit a companion broadcasts (companion/loop.py ``health_flags``).

DONE tells lockstep neighbours to stop waiting for the vehicle's states (it is about to exit),
so it must mean "landed and disarmed after the flight", never "on the ground before it". The
telemetry is built from real pymavlink messages, as the link decodes them.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.flight import FlightPhase
from companion.link.telemetry import Telemetry
from companion.loop import health_flags
from companion.mesh import HealthFlags

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def telemetry(base_mode: int, landed_state: int) -> Telemetry:
    t = Telemetry()
    t.heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode, 0, 3, 3
    )
    t.extended_state = mavlink.MAVLink_extended_sys_state_message(0, landed_state)
    return t


ON_GROUND, IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize("phase", [FlightPhase.LANDING, FlightPhase.AUTOPILOT, FlightPhase.DONE])
def test_landed_and_disarmed_after_the_flight_is_done(phase):
    flags = health_flags(telemetry(DISARMED, ON_GROUND), phase, None)
    assert flags & HealthFlags.DONE and flags & HealthFlags.LANDED
    assert not flags & HealthFlags.ARMED


@pytest.mark.parametrize(
    "phase",
    [
        FlightPhase.CONNECTING,
        FlightPhase.PREFLIGHT,
        FlightPhase.WAITING_START,
        FlightPhase.ARMING,
        FlightPhase.FLYING,
        FlightPhase.HOLDING,
    ],
)
def test_on_the_ground_before_or_during_the_flight_is_not_done(phase):
    flags = health_flags(telemetry(DISARMED, ON_GROUND), phase, None)
    assert flags & HealthFlags.LANDED and not flags & HealthFlags.DONE


@pytest.mark.parametrize(
    ("base_mode", "landed_state"), [(ARMED, ON_GROUND), (ARMED, IN_AIR), (DISARMED, IN_AIR)]
)
def test_a_landing_not_yet_disarmed_on_the_ground_is_not_done(base_mode, landed_state):
    flags = health_flags(telemetry(base_mode, landed_state), FlightPhase.LANDING, None)
    assert flags & HealthFlags.LANDING and not flags & HealthFlags.DONE
