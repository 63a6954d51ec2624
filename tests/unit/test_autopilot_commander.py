"""The commander's rules on their own clock: mode gates, arming checks, failsafes, auto-disarm."""

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.commander import BOOT_S, Commander
from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.params import ParamStore, param_specs

OK = mavlink.MAV_RESULT_ACCEPTED
LATER = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


class Recorder:
    def __init__(self):
        self.modes, self.armed, self.texts = [], [], []


def _commander(**params):
    rec = Recorder()
    store = ParamStore(param_specs(), params)
    c = Commander(
        store,
        on_mode=rec.modes.append,
        on_armed=rec.armed.append,
        notify=lambda sev, text: rec.texts.append((sev, text)),
    )
    return c, rec


def test_boots_in_hold_uninit_then_standby():
    c, _ = _commander()
    assert c.nav_state is NavState.HOLD
    assert c.system_status(0.5) == mavlink.MAV_STATE_UNINIT
    assert c.system_status(BOOT_S) == mavlink.MAV_STATE_STANDBY
    assert c.arm(0.5, landed=True, offboard_valid=False, force=False).result == LATER


def test_offboard_gate_while_armed():
    c, _ = _commander()
    assert c.arm(2.0, True, False, False).result == OK
    refused = c.request_mode(NavState.OFFBOARD, offboard_valid=False)
    assert refused.result == LATER and "OFFBOARD" in refused.text
    assert c.nav_state is NavState.HOLD
    assert c.request_mode(NavState.OFFBOARD, offboard_valid=True).result == OK
    assert c.nav_state is NavState.OFFBOARD


def test_offboard_selected_disarmed_without_signal_blocks_arming():
    c, _ = _commander()
    assert c.request_mode(NavState.OFFBOARD, offboard_valid=False).result == OK
    outcome = c.arm(2.0, True, False, False)
    assert outcome.result == LATER and "health" in outcome.text
    assert c.arm(2.0, True, True, False).result == OK


@pytest.mark.parametrize("mode", [NavState.POSCTL, NavState.MANUAL, NavState.MISSION])
def test_modes_needing_rc_or_a_mission_never_run_armed(mode):
    c, _ = _commander()
    c.arm(2.0, True, False, False)
    assert c.request_mode(mode, True).result == LATER
    assert c.nav_state is NavState.HOLD


def test_disarm_needs_landed_unless_forced():
    c, rec = _commander()
    c.arm(2.0, True, False, False)
    assert c.disarm(3.0, landed=False, force=False).result == LATER
    assert c.armed
    assert c.disarm(3.0, landed=False, force=True).result == OK
    assert rec.armed == [True, False]


@pytest.mark.parametrize(
    ("action", "mode"),
    [(0, NavState.RTL), (1, NavState.RTL), (3, NavState.RTL), (4, NavState.LAND),
     (5, NavState.HOLD)],
)  # fmt: skip
def test_offboard_loss_action(action, mode):
    c, rec = _commander(COM_OBL_RC_ACT=action)
    c.arm(2.0, True, True, False)
    c.request_mode(NavState.OFFBOARD, True)
    c.update(3.0, landed=False, offboard_valid=True)
    assert c.nav_state is NavState.OFFBOARD
    c.update(3.01, landed=False, offboard_valid=False)
    assert c.nav_state is mode
    assert c.user_intent is NavState.OFFBOARD
    assert c.system_status(3.01) == mavlink.MAV_STATE_CRITICAL
    assert rec.texts[-1][0] == mavlink.MAV_SEVERITY_CRITICAL


def test_offboard_loss_disarm_action_cuts_motors():
    c, _ = _commander(COM_OBL_RC_ACT=7)
    c.arm(2.0, True, True, False)
    c.request_mode(NavState.OFFBOARD, True)
    c.update(3.0, landed=False, offboard_valid=False)
    assert not c.armed


def test_failsafe_clears_on_mode_change_and_mode_returns_after_disarm():
    c, _ = _commander()
    c.arm(2.0, True, True, False)
    c.request_mode(NavState.OFFBOARD, True)
    c.update(3.0, landed=False, offboard_valid=False)
    assert c.failsafe is not None
    assert c.request_mode(NavState.HOLD, False).result == OK
    assert c.failsafe is None and c.system_status(3.0) == mavlink.MAV_STATE_ACTIVE
    c.request_mode(NavState.LAND, False)
    c.update(4.0, landed=True, offboard_valid=False)
    c.update(4.0 + 2.01, landed=True, offboard_valid=False)  # COM_DISARM_LAND = 2 s
    assert not c.armed
    assert c.nav_state is NavState.HOLD  # Land prevents arming: back to the last mode that did not


def test_preflight_auto_disarm_when_never_taken_off():
    c, _ = _commander(COM_DISARM_PRFLT=3.0)
    c.arm(2.0, True, False, False)
    c.update(4.9, landed=True, offboard_valid=False)
    assert c.armed
    c.update(5.01, landed=True, offboard_valid=False)
    assert not c.armed
