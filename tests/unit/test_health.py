"""The loop watchdog (companion/health.py): pure logic, every time handed in, so exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import ConfigError
from companion.config.loader import parse_fleet_config
from companion.health import (
    ClockOffset,
    HealthFault,
    HealthSettings,
    LoopHealth,
    brake,
    health_columns,
    no_climb,
    parse_health_section,
)

PERIOD = 0.01
FRESH = np.array([0.02, 0.03])


class Clocked:
    """A loop at 100 Hz whose autopilot stamps states ``boot_offset`` s behind this clock."""

    def __init__(self, settings: HealthSettings | None = None) -> None:
        self.health = LoopHealth(settings or HealthSettings(), PERIOD)
        self.now = 100.0
        self.boot_offset = 90.0

    def tick(self, *, late=0.0, compute=0.002, queued=0.0, ages=FRESH, dt=PERIOD, rate=1.0):
        """Advance ``dt``; the state read now was stamped ``queued`` s ago (plus transit)."""
        self.now += dt
        stamp = (self.now - self.boot_offset) * rate - queued - 0.001
        return self.health.observe(self.now, late, compute, stamp, self.now, ages)

    def run(self, seconds, **kw):
        return [self.tick(**kw) for _ in range(round(seconds / kw.get("dt", PERIOD)))]


def test_a_loop_on_time_with_fresh_states_stays_healthy():
    c = Clocked()
    verdicts = c.run(5.0)
    assert all(v.healthy for v in verdicts)
    assert not any(v.changed for v in verdicts)
    assert max(v.own_age_s for v in verdicts) < 0.002
    assert c.health.faults == dict.fromkeys(HealthFault, 0)


def test_one_long_gap_trips_at_once_and_resumes_only_after_the_clean_period():
    c = Clocked()
    c.run(2.0)
    v = c.tick(dt=0.2)
    assert (v.healthy, v.fault, v.changed) == (False, HealthFault.GAP, True)
    later = c.run(2.9)
    assert not any(x.healthy for x in later)
    back = c.run(0.2)
    assert any(x.healthy for x in back)
    first = next(x for x in back if x.healthy)
    assert first.changed and first.fault is None
    assert c.health.faults[HealthFault.GAP] == 1
    assert c.health.unhealthy_s == pytest.approx(3.0, abs=0.02)  # from the trip on


def test_a_new_fault_while_unhealthy_restarts_the_clean_period():
    c = Clocked()
    c.run(1.0)
    c.tick(dt=0.2)
    c.run(2.0)
    c.tick(dt=0.2)  # a second gap 2 s into the wait
    assert not any(x.healthy for x in c.run(2.9))
    assert any(x.healthy for x in c.run(0.2))


def test_a_state_that_waited_in_a_queue_is_stale_though_it_was_just_read():
    c = Clocked()
    c.run(1.0)
    verdicts = [c.tick(queued=0.03 * k) for k in range(1, 25)]  # a backlog building up
    assert all(v.healthy for v in verdicts[:8])  # up to 0.24 s: within the limit
    tripped = next(v for v in verdicts if not v.healthy)
    assert tripped.fault is HealthFault.OWN_STALE and tripped.own_age_s > 0.25


def test_a_jump_of_twice_the_age_limit_trips_on_one_tick():
    c = Clocked()
    c.run(1.0)
    v = c.tick(queued=0.6)
    assert not v.healthy and v.fault is HealthFault.OWN_STALE


def test_a_state_not_renewed_ages_on_this_clock():
    c = Clocked()
    c.run(1.0)
    stamp, received = c.now - c.boot_offset - 0.001, c.now  # the last state, read on time
    out = []
    for _ in range(40):  # 0.4 s without a new one
        c.now += PERIOD
        out.append(c.health.observe(c.now, 0.0, 0.002, stamp, received, FRESH))
    assert out[-1].own_age_s == pytest.approx(0.401, abs=0.002)
    assert not out[-1].healthy and out[-1].fault is HealthFault.OWN_STALE


def test_a_slow_simulator_clock_is_not_staleness():
    c = Clocked()
    verdicts = c.run(20.0, rate=0.6)  # a loaded SITL bridge, within clock_drift = 0.5 s/s
    assert all(v.healthy for v in verdicts)


def test_a_queue_growing_faster_than_the_drift_allowance_trips():
    c = Clocked()
    c.run(1.0)
    verdicts = [c.tick(queued=0.008 * k) for k in range(1, 200)]  # 0.8 s of wait per s
    tripped = [v for v in verdicts if not v.healthy]
    assert tripped and tripped[0].fault is HealthFault.OWN_STALE


def test_a_tight_drift_allowance_calls_a_slow_clock_stale():
    c = Clocked(HealthSettings(clock_drift=0.05))
    verdicts = c.run(5.0, rate=0.8)
    assert not verdicts[-1].healthy and verdicts[-1].fault is HealthFault.OWN_STALE


def test_clock_offset_follows_the_fastest_message_and_rises_slowly():
    clock = ClockOffset(drift=0.05)
    assert math.isinf(clock.age(0.0, 1.0))
    clock.observe(stamp_s=0.0, received=10.0)
    clock.observe(stamp_s=1.0, received=10.9)  # faster path: offset down to 9.9
    assert clock.offset == pytest.approx(9.9)
    clock.observe(stamp_s=2.0, received=12.5)  # 0.6 s queued: offset rises by 0.05 * 1.6 only
    assert clock.offset == pytest.approx(9.98)
    assert clock.age(2.0, 12.5) == pytest.approx(0.52)


def test_every_neighbour_stale_is_a_fault_one_is_not():
    c = Clocked()
    c.run(1.0)
    assert all(v.healthy for v in c.run(1.0, ages=np.array([0.02, 5.0])))
    out = c.run(0.2, ages=np.array([0.4, 5.0]))
    assert [v.healthy for v in out[:10]] == [True] * 9 + [False]
    assert out[9].fault is HealthFault.NEIGHBOURS_STALE


def test_no_heard_neighbour_is_no_verdict_on_the_mesh():
    c = Clocked()
    assert all(v.healthy for v in c.run(2.0, ages=np.array([np.inf, np.inf])))
    assert all(v.healthy for v in c.run(2.0, ages=np.array([])))


def test_many_overrunning_ticks_trip_after_a_full_window_few_do_not():
    c = Clocked()
    few = [c.tick(late=0.06 if k % 10 == 0 else 0.0) for k in range(300)]
    assert all(v.healthy for v in few)
    slightly = [c.tick(late=0.03) for _ in range(300)]  # every tick 3 periods late: within
    assert all(v.healthy for v in slightly)
    many = [c.tick(compute=0.06 if k % 2 == 0 else 0.002) for k in range(200)]
    tripped = [v for v in many if not v.healthy]
    assert tripped and tripped[0].fault is HealthFault.OVERRUN
    assert tripped[0].overrun_fraction > 0.3


def test_a_slow_start_is_no_verdict_until_the_window_is_full():
    c = Clocked()
    out = [c.tick(late=0.08) for _ in range(50)]
    assert all(v.healthy for v in out)


def test_recorder_columns():
    c = Clocked()
    assert health_columns(None)[0] == "" and math.isnan(health_columns(None)[1])
    assert health_columns(c.tick())[0] == "ok"
    assert health_columns(c.tick(dt=0.5))[0] == "gap"


def _config(section):
    data = {
        "fleet": {"name": "h", "safety_distance_m": 0.2},
        "controller": {"rate_hz": 50.0},
        "mission": {
            "duration_s": 10.0,
            "segments": [{"kind": "hold", "start_s": 0.0}],
            "formations": [{"name": "f", "start_s": 0.0, "offsets": {"V1": [0, 0, 0]}}],
        },
        "vehicles": [{"id": "V1", "role": "leader", "initial": [0.0, 0.0, 0.0, 0.0]}],
    }
    if section is not None:
        data["health"] = section
    return parse_fleet_config(data)


def test_health_section_defaults_overrides_and_one_line_errors():
    assert parse_health_section(_config(None)) == HealthSettings()
    s = parse_health_section(_config({"max_gap_s": 0.3, "resume_after_s": 1.0}))
    assert (s.max_gap_s, s.resume_after_s) == (0.3, 1.0)
    assert LoopHealth.for_fleet(_config({"enabled": False})) is None
    assert LoopHealth.for_fleet(_config(None)).period_s == pytest.approx(0.02)
    for bad in ({"max_gap_s": -1.0}, {"max_gap": 0.1}, {"max_own_age_s": math.nan}):
        with pytest.raises(ConfigError) as err:
            parse_health_section(_config(bad))
        assert "\n" not in str(err.value) and "health." in str(err.value)


def test_degraded_commands_never_climb_away():
    up = np.array([0.5, -1.0, 4.0])
    assert no_climb(up, np.array([0.0, 0.0, 0.0]))[2] == 0.0  # hovering: no push up
    assert no_climb(up, np.array([0.0, 0.0, 0.4]))[2] == 0.0  # climbing: none either
    assert no_climb(up, np.array([0.0, 0.0, -1.0]))[2] == pytest.approx(2.0)  # stop a descent
    assert list(no_climb(up, np.zeros(3))[:2]) == [0.5, -1.0]  # sideways untouched
    assert no_climb(np.array([0.0, 0.0, -3.0]), np.zeros(3))[2] == -3.0  # down is allowed
    b = brake(np.array([1.0, 0.0, 0.6]))
    assert list(b) == pytest.approx([-2.0, 0.0, -1.2])  # damps; a climb is braked downwards
    assert no_climb(b, np.array([1.0, 0.0, 0.6]))[2] == b[2]


def test_the_start_up_heap_is_frozen_so_a_full_collection_in_flight_is_cheap():
    import gc

    from companion.health import freeze_startup_heap

    try:
        frozen = freeze_startup_heap()
        assert frozen > 0 and gc.get_freeze_count() == frozen
        before = len(gc.get_objects())
        junk = [[k] for k in range(1000)]  # made after the freeze: still collected normally
        assert len(gc.get_objects()) >= before + 1000
        del junk
    finally:
        gc.unfreeze()
    assert gc.get_freeze_count() == 0
