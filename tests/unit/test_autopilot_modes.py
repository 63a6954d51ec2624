"""PX4's mode encoding: the custom_mode words and base_mode bits a real PX4 sends."""

import pytest
from pymavlink import mavutil

from sitl_bridge.autopilot import modes
from sitl_bridge.autopilot.modes import NavState


@pytest.mark.parametrize(
    ("mode", "word"),
    [
        (NavState.OFFBOARD, 393216),
        (NavState.HOLD, 50593792),
        (NavState.TAKEOFF, 33816576),
        (NavState.LAND, 100925440),
        (NavState.POSCTL, 196608),
        (NavState.RTL, 0x05040000),
    ],
)
def test_custom_mode_words_match_px4(mode, word):
    assert mode.custom_mode == word
    assert modes.nav_state_from_custom_mode(word) is mode


def test_pymavlink_decodes_our_words_as_px4_modes():
    # pymavlink's own PX4 decoder is an independent check of the layout.
    assert mavutil.interpret_px4_mode(0x1D, NavState.HOLD.custom_mode) == "LOITER"
    assert mavutil.interpret_px4_mode(0x91, NavState.OFFBOARD.custom_mode) == "OFFBOARD"
    assert mavutil.interpret_px4_mode(0x9D, NavState.RTL.custom_mode) == "RTL"


def test_base_mode_as_observed_on_px4():
    assert modes.base_mode(NavState.HOLD, armed=False) == 0x1D
    assert modes.base_mode(NavState.HOLD, armed=True) == 0x9D
    assert modes.base_mode(NavState.OFFBOARD, armed=True) == 0x91
    assert modes.base_mode(NavState.TAKEOFF, armed=True) == 0x9D


def test_do_set_mode_pairs():
    assert modes.nav_state_for(6, 0) is NavState.OFFBOARD  # MAVSDK's (129, 6, 0)
    assert modes.nav_state_for(4, 3) is NavState.HOLD  # MAVSDK's (129, 4, 3)
    assert modes.nav_state_for(4, 9) is None
    assert modes.nav_state_for(42, 0) is None
