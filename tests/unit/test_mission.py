"""Mission references: analytic derivatives match numeric ones, and switches are smooth."""

import math

import numpy as np
import pytest

from companion.control import mission as m


def _vl():
    segs = [
        m.Takeoff(0.0, 1.5, 3.0),
        m.Hold(3.0),
        m.Lemniscate(10.0, (2.0, 1.0, 0.5), 20.0, 4.0),
        m.Goto(70.0, (1.0, 2.0, 1.0), 5.0),
        m.Land(80.0, 4.0),
    ]
    return m.VirtualLeader((0.0, 0.0, 0.0), math.pi, segs, 90.0)


@pytest.mark.parametrize("t", np.linspace(0.05, 89.9, 97))
def test_virtual_leader_derivatives_match_finite_differences(t):
    vl = _vl()
    h = 1e-4
    a, b, c = vl.evaluate(t - h), vl.evaluate(t), vl.evaluate(t + h)
    np.testing.assert_allclose((c.position - a.position) / (2 * h), b.velocity, atol=2e-4)
    np.testing.assert_allclose((c.velocity - a.velocity) / (2 * h), b.acceleration, atol=2e-3)


def test_segments_join_at_rest_so_the_reference_is_c2():
    vl = _vl()
    for t in (3.0, 10.0, 70.0, 80.0):
        for dt in (-1e-7, 1e-7):
            r = vl.evaluate(t + dt)
            assert np.linalg.norm(r.velocity) < 1e-5
            assert np.linalg.norm(r.acceleration) < 1e-3


def test_takeoff_goto_land_reach_their_targets():
    vl = _vl()
    assert vl.evaluate(3.0).position[2] == pytest.approx(1.5)
    np.testing.assert_allclose(vl.evaluate(79.0).position[:3], [1.0, 2.0, 1.0], atol=1e-9)
    assert vl.evaluate(90.0).position[2] == pytest.approx(0.0, abs=1e-9)
    assert vl.evaluate(50.0).position[3] == pytest.approx(math.pi)


def test_lemniscate_shape_and_speed():
    vl = _vl()
    pts = np.array([vl.evaluate(t).position[:3] for t in np.linspace(10, 70, 3001)])
    assert pts[:, 0].max() == pytest.approx(2.0, abs=1e-3)
    assert pts[:, 0].min() == pytest.approx(-2.0, abs=1e-3)
    assert abs(pts[:, 1]).max() == pytest.approx(1.0, abs=1e-3)
    assert pts[:, 2].min() >= 1.5 - 1e-9 and pts[:, 2].max() == pytest.approx(2.0, abs=1e-3)
    # Full speed at the centre crossing: omega * sqrt(ax^2 + 4 ay^2).
    speeds = [np.linalg.norm(vl.evaluate(t).velocity[:3]) for t in np.linspace(20, 60, 4001)]
    assert max(speeds) == pytest.approx(2 * math.pi / 20.0 * math.sqrt(4.0 + 4.0), rel=1e-3)


def test_formation_blend_is_smooth_and_reaches_the_new_offsets():
    a = m.Formation("a", 0.0, 0.0, {"L1": (1, 0, 0, 0), "L2": (-1, 0, 0, 0)})
    b = m.Formation("b", 10.0, 2.0, {"L1": (0, 1, 0, 0), "L2": (0, -1, 1, 0)})
    sched = m.FormationSchedule(["L1", "L2"], [a, b])
    np.testing.assert_allclose(sched.evaluate(5.0).position[:, :3], [[1, 0, 0], [-1, 0, 0]])
    np.testing.assert_allclose(sched.evaluate(12.5).position[:, :3], [[0, 1, 0], [0, -1, 1]])
    mid = sched.evaluate(11.0)
    np.testing.assert_allclose(mid.position[:, :3], [[0.5, 0.5, 0], [-0.5, -0.5, 0.5]])
    h = 1e-5
    for t in np.linspace(9.9, 12.1, 23):
        lo, hi = sched.evaluate(t - h), sched.evaluate(t + h)
        np.testing.assert_allclose(
            (hi.position - lo.position) / (2 * h), sched.evaluate(t).velocity, atol=1e-4
        )
    assert sched.active(9.0) == "a" and sched.active(10.5) == "b"


def test_shapes():
    tet = m.tetrahedron_offsets(1.0)[:, :3]
    d = np.linalg.norm(tet[:, None] - tet[None], axis=-1)
    edges = d[np.triu_indices(4, 1)]
    np.testing.assert_allclose(edges, edges[0])  # regular
    np.testing.assert_allclose(np.linalg.norm(tet, axis=1), 1.0)
    np.testing.assert_allclose(tet.mean(axis=0), 0.0, atol=1e-12)
    poly = m.polygon_offsets(6, 2.0)
    np.testing.assert_allclose(np.linalg.norm(poly[:, :3], axis=1), 2.0)


def test_operator_formation_switch_replans_smoothly():
    a = m.Formation("a", 0.0, 0.0, {"L1": (1, 0, 0, 0)})
    b = m.Formation("b", 10.0, 2.0, {"L1": (0, 1, 0, 0)})
    sched = m.FormationSchedule(["L1"], [a, b])
    assert sched.switch_to("a", 11.0) == 12.0  # waits for the blend into "b" to finish
    assert [f.name for f in sched.formations] == ["a", "b", "a"]
    np.testing.assert_allclose(sched.evaluate(20.0).position[0, :3], [1, 0, 0])
    h = 1e-5
    for t in np.linspace(11.5, 14.5, 31):  # C1 through the re-planned blend
        lo, hi = sched.evaluate(t - h), sched.evaluate(t + h)
        np.testing.assert_allclose(
            (hi.position - lo.position) / (2 * h), sched.evaluate(t).velocity, atol=1e-4
        )
    sched2 = m.FormationSchedule(["L1"], [a, b])
    sched2.switch_to("b", 5.0)  # before the planned switch: it replaces it
    assert [f.start_s for f in sched2.formations] == [0.0, 5.0]
    with pytest.raises(ValueError, match="unknown formation"):
        sched2.switch_to("c", 6.0)
