"""The mesh's per-neighbour clock offset estimate (companion/mesh/clockoffset.py)."""

from __future__ import annotations

import math
import random

from companion.mesh.clockoffset import OffsetEstimator, outside_window

S = 1_000_000_000


def test_the_minimum_of_receive_minus_send_is_the_offset_plus_the_delay_floor():
    rng = random.Random(1)
    est = OffsetEstimator(window_s=10.0)
    offset_ns, floor_ns = -1_400_000_000, 200_000  # sender 1.4 s ahead, 0.2 ms floor
    t = 50 * S
    for _ in range(500):
        t += 20_000_000
        delay = floor_ns + int(rng.expovariate(1 / 5e6))  # queueing: 5 ms mean on top
        sent = t - offset_ns - delay
        est.add(t, sent)
    assert abs(est.offset_s - (offset_ns + floor_ns) * 1e-9) < 1e-4
    assert est.samples == 500


def test_the_window_follows_a_clock_that_is_corrected():
    est = OffsetEstimator(window_s=3.0)
    t = 10 * S
    for _ in range(200):  # 4 s at +0.5 s
        t += 20_000_000
        est.add(t, t - 500_000_000)
    assert math.isclose(est.offset_s, 0.5, abs_tol=1e-9)
    for _ in range(250):  # chrony steps it: 5 s at +0.01 s
        t += 20_000_000
        est.add(t, t - 10_000_000)
    assert math.isclose(est.offset_s, 0.01, abs_tol=1e-9)


def test_our_clock_stepping_back_restarts_the_estimate():
    est = OffsetEstimator()
    est.add(100 * S, 100 * S - 3 * S)
    est.add(90 * S, 90 * S - 20_000_000)
    assert math.isclose(est.offset_s, 0.02, abs_tol=1e-9)


def test_no_packet_no_estimate_and_the_window_limits():
    assert math.isnan(OffsetEstimator().offset_s)
    assert not outside_window(math.nan, 0.3, 0.2)
    assert not outside_window(0.29, 0.3, 0.2) and not outside_window(-0.19, 0.3, 0.2)
    assert outside_window(0.31, 0.3, 0.2) and outside_window(-0.21, 0.3, 0.2)
