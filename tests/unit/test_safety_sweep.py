"""The Monte Carlo sweep's parts: draws, saved fleet files, ``[safety.sweep]``, statistics."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from companion.config import ConfigError, build_graph, load_fleet_config, parse_fleet_config
from companion.safety_settings import parse_safety_section
from sitl_bridge.fleet.sweep.config import SweepSettings, Topology, parse_sweep_section
from sitl_bridge.fleet.sweep.draw import ARMS, arm_table, draw_scenario
from sitl_bridge.fleet.sweep.stats import arm_summary, clopper_pearson, paired_costs
from sitl_bridge.toml_write import dumps
from tests.conftest import PAPER, minimal_fleet


@pytest.fixture(scope="module")
def paper():
    return load_fleet_config(PAPER), tomllib.loads(PAPER.read_text())


def test_toml_writer_round_trips_fleet_files_and_exact_floats(paper):
    _, raw = paper
    assert tomllib.loads(dumps(raw)) == raw
    tricky = {
        "a": {"x": 0.1 + 0.2, "tiny": 1e-300, "neg": -0.0, "big": 123456789012345678, "on": True},
        "s": {"quote": 'say "hi"\\', "unicode": "Kármán", "odd key": [1, 2.5, "x"], "e": []},
        "list": [{"id": "A", "inner": {"k": [0.0, 1.0]}}, {"id": "B", "t": {"u": 1}}],
    }
    back = tomllib.loads(dumps(tricky, header="two\nlines"))
    assert back == tricky and math.copysign(1.0, back["a"]["neg"]) == -1.0


def test_sweep_section_defaults_and_one_line_errors(paper):
    config, _ = paper
    assert parse_sweep_section(config).duration_s == 25.0
    data = minimal_fleet()
    defaults = parse_sweep_section(parse_fleet_config(data))
    safety_m = parse_fleet_config(data).fleet.safety_distance_m
    assert defaults == SweepSettings(min_spacing_m=2.0 * safety_m)
    bad = [
        ({"region_m": [1, 0, 0, 1]}, "safety.sweep.region_m: expected [x_min, x_max"),
        ({"min_spacing_m": 0.2}, "safety.sweep.min_spacing_m: must exceed"),
        ({"wind_sigma_m_s": [2, 1]}, "safety.sweep.wind_sigma_m_s: expected [low, high]"),
        ({"wind_mean_m_s": [-1, 1]}, "safety.sweep.wind_mean_m_s: values must be >= 0"),
        ({"topology": "mesh"}, "safety.sweep.topology: must be one of"),
        ({"seeds": 3}, "safety.sweep.seeds: unknown key"),
        ({"wind_start_s": [0, 99]}, "safety.sweep.wind_start_s: 99 s is after the mission"),
    ]
    for table, fragment in bad:
        data = minimal_fleet()
        data["safety"] = {"sweep": table}
        with pytest.raises(ConfigError) as err:
            parse_sweep_section(parse_fleet_config(data))
        assert fragment in str(err.value) and "\n" not in str(err.value), table
    # [safety] itself accepts (and leaves alone) its sweep table.
    data = minimal_fleet()
    data["safety"] = {"filter": "cbf", "sweep": {"seed": 1}}
    parse_safety_section(parse_fleet_config(data))


def test_draws_are_reproducible_spaced_and_inside_the_ranges(paper):
    config, _ = paper
    s = parse_sweep_section(config)
    a, b = draw_scenario(config, s, 7), draw_scenario(config, s, 7)
    assert np.array_equal(a.initial, b.initial) and a.wind == b.wind
    assert not np.array_equal(a.initial, draw_scenario(config, s, 8).initial)
    for k in range(30):
        d = draw_scenario(config, s, k)
        xy = d.initial[:, :2]
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 9
        assert gaps.min() >= s.min_spacing_m and (d.initial[:, 2] == 0).all()
        for v, start in zip(config.vehicles, xy, strict=True):
            if v.role.value == "leader":
                assert np.hypot(*(start - v.initial[:2])) <= s.leader_jitter_m + 1e-12
            else:
                assert s.region_m[0] <= start[0] <= s.region_m[1]
                assert s.region_m[2] <= start[1] <= s.region_m[3]
        sigma = d.wind["sigma_m_s"]
        assert s.wind_sigma_m_s[0] <= sigma[0] <= s.wind_sigma_m_s[1] and sigma[2] == sigma[0] / 2
        assert s.wind_mean_m_s[0] <= d.wind["mean_speed_m_s"] <= s.wind_mean_m_s[1]
        assert d.neighbours is None


def test_random_graphs_reach_every_follower_and_keep_targets_apart(paper):
    import dataclasses

    config, raw = paper
    s = dataclasses.replace(parse_sweep_section(config), topology=Topology.RANDOM)
    graphs = set()
    for k in range(10):
        d = draw_scenario(config, s, k)
        fleet = parse_fleet_config(arm_table(raw, d, "expanded"))  # refuses unreachable graphs
        graph = build_graph(fleet)
        graphs.add(tuple(tuple(v.neighbours) for v in fleet.vehicles))
        lids = [v.id for v in fleet.leaders]
        for formation in fleet.mission.formations:
            offsets = np.array([formation.offsets[x] for x in lids])[:, :3]
            pts = np.vstack([graph.containment_weights @ offsets, offsets])
            gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 9
            assert gaps.min() >= s.min_target_spacing_m
    assert len(graphs) > 5


def test_each_arm_is_a_complete_fleet_file_with_its_switches(paper):
    config, raw = paper
    d = draw_scenario(config, parse_sweep_section(config), 3)
    for arm, switches in ARMS.items():
        table = tomllib.loads(dumps(arm_table(raw, d, arm)))
        fleet = parse_fleet_config(table)
        assert fleet.controller.collision_avoidance is switches["collision_avoidance"]
        assert parse_safety_section(fleet).filter.value == switches["filter"]
        assert "sweep" not in table["safety"]
        np.testing.assert_array_equal([v.initial for v in fleet.vehicles], d.initial)
        assert table["wind"]["seed"] == d.wind["seed"]


def test_clopper_pearson_is_exact_and_honest_at_zero():
    lo, hi = clopper_pearson(0, 1000)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 1000), rel=1e-9)
    lo, hi = clopper_pearson(5, 1000)
    assert lo == pytest.approx(0.001625, abs=1e-6) and hi == pytest.approx(0.011629, abs=1e-6)
    lo, hi = clopper_pearson(1000, 1000)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 1000), rel=1e-9)


def _run(sep, iae=1.0, intervene=0.0):
    return {
        "min_separation_m": sep,
        "collisions": int(sep < 0.2),
        "containment_error_rms_m": 0.01,
        "tracking_error_rms_m": 0.02,
        "iae": iae,
        "converge_time_s": None if sep < 0.1 else 3.0,
        "safety_intervention_fraction": intervene,
        "safety_correction_mean_m_s2": 1.0 if intervene else 0.0,
        "safety_fallback_samples": 0,
    }


def test_arm_summary_counts_runs_below_the_safety_distance_and_pairs_draws():
    runs = [_run(0.05), _run(0.19), _run(0.3), {"error": "boom"}]
    a = arm_summary(runs, 0.2)
    assert (a["runs"], a["errors"], a["collisions"]) == (3, 1, 2)
    assert a["collision_rate"] == pytest.approx(2 / 3)
    assert a["min_separation_m"]["min"] == 0.05 and a["converge_time_s"]["never"] == 1
    by_draw = {
        k: {"filtered": _run(0.3, iae=2.0 + k), "expanded": _run(0.1, iae=1.0)} for k in range(4)
    }
    cost = paired_costs(by_draw, "filtered", "expanded")
    assert cost["draws"] == 4 and cost["iae"]["mean"] == pytest.approx(2.5)
    assert cost["iae"]["relative_mean"] == pytest.approx(2.5)
