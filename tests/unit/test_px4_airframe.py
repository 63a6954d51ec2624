"""What flying a real PX4 SIH taught: its truth on the companions' clocks, its estimator's
boot parameters, its drag, and a home PX4 sets again at arming."""

import math
import tomllib

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.config import ConfigError, parse_fleet_config
from companion.control.actuation import drag_compensated
from companion.control.settings import CommandLimits
from sitl_bridge.config import load_simulation_config
from sitl_bridge.px4sitl.timewarp import clock_offsets, mission_time, resample
from tests.conftest import minimal_fleet


def _slow_px4_clock(host: np.ndarray) -> np.ndarray:
    """Mission time of a PX4 whose clock runs 1.1 % slow and stalls 0.44 s at host 60 s."""
    return 0.989 * (host - 20.0) - np.where(host > 60.0, np.minimum(host - 60.0, 0.44), 0.0)


def _path(t):
    return 0.9 * np.sin(2 * np.pi * t / 60.0)


def test_truth_follows_the_companions_clock_not_one_offset():
    rng = np.random.default_rng(3)
    host_rows = np.arange(0.0, 140.0, 0.02) + rng.uniform(0, 0.005, 7000)  # tick jitter
    logged = clock_offsets(host_rows, _slow_px4_clock(host_rows))
    host = np.arange(0.0, 140.0, 0.02)
    truth = {
        "t": host,
        "x": _path(_slow_px4_clock(host))[:, None],  # SIH flies on PX4's clock
        "mode": np.array([["flying"]] * len(host)),
    }
    warped = resample(truth, mission_time(host, [logged]), 0.02)
    inside = (warped["t"] > 1.0) & (warped["t"] < 110.0)
    error = warped["x"][inside, 0] - _path(warped["t"][inside])
    assert np.abs(error).max() < 0.01
    assert warped["mode"][0, 0] == "flying"
    # what one median offset did: the ends of the flight half a second off
    offset = np.median(logged[1])
    assert np.abs(truth["x"][:, 0] - _path(host - offset)).max() > 0.05


def test_mission_time_never_runs_backwards_and_needs_a_log():
    host = np.linspace(0.0, 10.0, 501)
    wall = np.linspace(0.0, 10.0, 501)
    jumpy = wall - np.where(wall > 5.0, -0.3, 0.0)  # a companion clock stepping back 0.3 s
    t = mission_time(host, [clock_offsets(wall, jumpy)])
    assert np.all(np.diff(t) >= 0.0)
    with pytest.raises(ValueError, match="no companion logged"):
        mission_time(host, [])


def _fleet_with(extra: str):
    """The minimal fleet with TOML tables added (``extra`` is TOML text)."""
    data = minimal_fleet()
    for name, table in tomllib.loads(extra).items():
        data.setdefault(name, {}).update(table)
    return parse_fleet_config(data)


def test_px4_only_parameters_keep_their_type():
    sim = load_simulation_config(
        _fleet_with("\n[sitl.px4_params]\nEKF2_HGT_REF = 0\nEKF2_BARO_NOISE = 0.1\n")
    )
    assert sim.sitl.px4_params == {"EKF2_HGT_REF": 0, "EKF2_BARO_NOISE": 0.1}
    assert isinstance(sim.sitl.px4_params["EKF2_HGT_REF"], int)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("ekf2_hgt_ref = 0", "not a PX4 parameter name"),
        ("EKF2_HGT_REF_TOO_LONG_X = 0", "not a PX4 parameter name"),
        ("EKF2_HGT_REF = true", "expected a number"),
        ("EKF2_HGT_REF = 'baro'", "expected a number"),
        ("EKF2_BARO_NOISE = nan", "finite"),
        ("MAV_SYS_ID = 4", r"index \+ 1"),
    ],
)
def test_bad_px4_only_parameters_are_one_line_errors(line, message):
    with pytest.raises(ConfigError, match=message) as info:
        load_simulation_config(_fleet_with(f"\n[sitl.px4_params]\n{line}\n"))
    assert "\n" not in str(info.value) and "sitl.px4_params." in str(info.value)


def test_drag_compensation_adds_drag_back_within_the_limits():
    limits = CommandLimits(max_acc_xy_m_s2=4.0, max_acc_up_m_s2=2.0, max_acc_down_m_s2=3.0)
    out = drag_compensated(
        np.array([0.5, -0.2, 0.1]), np.array([0.9, 0.3, -0.1]), (1, 1, 1), limits
    )
    np.testing.assert_allclose(out, [1.4, 0.1, 0.0])
    big = drag_compensated(np.array([3.5, 0.0, 1.9]), np.array([2.0, 0.0, 1.0]), (1, 1, 1), limits)
    assert math.hypot(big[0], big[1]) == pytest.approx(4.0) and big[2] == 2.0
    none = drag_compensated(np.array([0.5, 0.0, 0.0]), np.array([5.0, 5.0, 5.0]), (0, 0, 0), limits)
    np.testing.assert_allclose(none, [0.5, 0.0, 0.0])


def test_drag_compensation_is_read_and_checked():
    assert _fleet_with("").controller.drag_per_s == (0.0, 0.0, 0.0)
    ok = _fleet_with("[controller]\ndrag_compensation = [1, 1, 1]\n")
    assert ok.controller.drag_per_s == (1.0, 1.0, 1.0)
    for bad in ("[1, 1]", "[-1, 0, 0]", "[11, 0, 0]"):
        with pytest.raises(ConfigError, match="drag_compensation"):
            _fleet_with(f"[controller]\ndrag_compensation = {bad}\n")


def _home(mav, z_ned: float) -> bytes:
    lat, lon = 473977420, 85455940
    q = [1.0, 0.0, 0.0, 0.0]
    return mav.home_position_encode(lat, lon, 488000, 0.0, 0.0, z_ned, q, 0, 0, 0).pack(mav)


def _origin(mav) -> bytes:
    return mav.gps_global_origin_encode(473977420, 85455940, 488000).pack(mav)


def _latched_autopilot(home_z: float):
    """A companion's autopilot end that has latched a PX4 (no socket): (autopilot, encoder,
    source address), its frame learnt from an origin and a home at ``home_z`` (local NED)."""
    from companion.link.connection import MavlinkConnection
    from companion.link.px4 import Px4Autopilot
    from companion.link.url import LinkUrl

    link = MavlinkConnection(LinkUrl("udpin", "127.0.0.1", 9), 3)
    ap = Px4Autopilot(link, 3, fleet_origin=frames.GeodeticOrigin(47.397742, 8.545594, 488.0))
    mav, src = mavlink.MAVLink(None, srcSystem=3, srcComponent=1), ("127.0.0.1", 14580)
    hb = mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY
    ).pack(mav)
    ap.ingest(hb + _origin(mav) + _home(mav, home_z), src, at=1.0)
    return ap, mav, src


def test_heights_follow_the_home_px4_sets_at_arming_until_the_take_off():
    ap, mav, src = _latched_autopilot(0.02)
    assert ap.local_frame.origin_enu[2] == pytest.approx(0.02)
    ap.ingest(_home(mav, -0.65), src, at=2.0)  # the EKF's height moved; PX4 armed, set home
    assert ap.local_frame.origin_enu[2] == pytest.approx(-0.65)
    ap.freeze_local_frame()
    ap.ingest(_home(mav, -0.9), src, at=3.0)  # PX4's in-air home correction: heights keep
    assert ap.local_frame.origin_enu[2] == pytest.approx(-0.65)


def test_real_px4s_start_as_far_apart_as_their_boot_offsets():
    from sitl_bridge.px4sitl.fleet import start_delays

    delays = start_delays({"L2": 4.0, "L3": 1.5}, ("L1", "L2", "L3"))
    assert delays == {"L1": 4.0, "L2": 0.0, "L3": 2.5}  # L2's clock reads furthest: it boots first
    assert start_delays({}, ("L1", "L2")) == {"L1": 0.0, "L2": 0.0}
    assert start_delays({"L1": -2.0}, ("L1", "L2")) == {"L1": 2.0, "L2": 0.0}


def _lpn(mav, t_ms, z, vz=0.0):
    return mav.local_position_ned_encode(t_ms, 0.0, 0.0, z, 0.0, 0.0, vz).pack(mav)


def test_an_estimator_reset_in_flight_moves_the_frame_not_the_vehicle():
    ap, mav, src = _latched_autopilot(0.0)
    ap.ingest(_lpn(mav, 1000, -0.02), src, at=1.0)
    ap.ingest(_lpn(mav, 1020, 0.5), src, at=1.02)  # frame not kept yet: not absorbed
    assert ap.state.position[2] == pytest.approx(-0.5)
    ap.freeze_local_frame()
    t, z = 2000, -3.0
    ap.ingest(_lpn(mav, t, z, vz=-0.5), src, at=2.0)  # climbing at 0.5 m/s
    for _ in range(5):  # real motion, explained by the velocity: kept
        t, z = t + 20, z - 0.01
        ap.ingest(_lpn(mav, t, z, vz=-0.5), src, at=t / 1000)
    height = ap.state.position[2]
    ap.ingest(_lpn(mav, t + 20, z - 0.01 + 1.35, vz=-0.5), src, at=(t + 20) / 1000)  # reset
    assert ap.state.position[2] == pytest.approx(height + 0.01, abs=1e-6)
    assert ap.resets.resets == 2  # the ground step was seen but not absorbed
    ap.ingest(_lpn(mav, t + 40, z - 0.02 + 1.35, vz=-0.5), src, at=(t + 40) / 1000)
    assert ap.state.position[2] == pytest.approx(height + 0.02, abs=1e-6)
