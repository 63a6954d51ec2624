"""Stream scheduling on the bridge clock: PX4's rates, SET_MESSAGE_INTERVAL semantics."""

import pytest

from sitl_bridge.autopilot.streams import GCS_RATES_HZ, ONBOARD_RATES_HZ, StreamSchedule
from sitl_bridge.autopilot.telemetry import BUILDERS, STREAMABLE


def _count(schedule, tick_us, seconds):
    counts = {}
    for k in range(round(seconds * 1e6 / tick_us)):
        for name in schedule.due(k * tick_us):
            counts[name] = counts.get(name, 0) + 1
    return counts


def test_every_default_stream_has_a_builder():
    assert set(ONBOARD_RATES_HZ) <= STREAMABLE
    assert set(GCS_RATES_HZ) <= STREAMABLE
    assert "AUTOPILOT_VERSION" in BUILDERS and "AUTOPILOT_VERSION" not in STREAMABLE


@pytest.mark.parametrize("tick_us", [10_000, 4_000])
def test_rates_at_100_hz_ticks_match_px4_up_to_the_tick_rate(tick_us):
    counts = _count(StreamSchedule(ONBOARD_RATES_HZ, STREAMABLE), tick_us, 10.0)
    tick_hz = 1e6 / tick_us
    for name, hz in ONBOARD_RATES_HZ.items():
        expected = min(hz, tick_hz) * 10.0
        assert abs(counts[name] - expected) <= max(1.0, 0.12 * expected), name


def test_set_message_interval_default_stop_and_unknown():
    s = StreamSchedule(ONBOARD_RATES_HZ, STREAMABLE)
    assert s.set_interval("HEARTBEAT", 50_000, 0)  # 20 Hz
    assert _count(s, 10_000, 1.0)["HEARTBEAT"] == 20
    assert s.set_interval("HEARTBEAT", 0, 0)  # back to PX4's 1 Hz
    assert s.interval_us("HEARTBEAT") == 1_000_000
    assert s.set_interval("ATTITUDE", -1, 0)
    assert "ATTITUDE" not in _count(s, 10_000, 1.0)
    assert s.interval_us("ATTITUDE") == -1
    assert not s.set_interval("AUTOPILOT_VERSION", 100_000, 0)
    assert not s.set_interval("NO_SUCH_MESSAGE", 100_000, 0)


def test_a_late_stream_does_not_burst():
    s = StreamSchedule(ONBOARD_RATES_HZ, STREAMABLE)
    s.due(0)
    assert s.due(5_000_000).count("ATTITUDE") == 1
    assert "ATTITUDE" not in s.due(5_001_000)
