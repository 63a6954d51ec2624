"""`fleet sim` / `fleet compare` end to end, and the paper's claims measured on paper.toml."""

import csv
import io
import json

import numpy as np
import pytest

from companion.config import load_fleet_config
from sitl_bridge.config import PlantKind, load_simulation_config
from sitl_bridge.fleet.metrics import hull_distance
from sitl_bridge.fleet.progress import ProgressBar
from sitl_bridge.fleet.rundir import score
from sitl_bridge.fleet.sim import RunOptions, simulate, with_safety_filter
from tests.conftest import PAPER, run_fleet

CONTRACT_METRICS = {
    "min_separation_m",
    "collisions",
    "containment_error_rms_m",
    "tracking_error_rms_m",
    "iae",
    "control_effort",
    "sim_time_s",
    "wall_time_s",
}


_fleet = run_fleet


@pytest.fixture(scope="module")
def paper():
    cfg = load_fleet_config(PAPER)
    return cfg, load_simulation_config(cfg)


@pytest.fixture(scope="module")
def paper_runs(paper):
    """The whole paper mission on the 6-DOF plant, with and without the expanded error.

    These are the paper's claims, so the safety filter is off (paper.toml turns it on).
    """
    cfg, sim = paper
    cfg = with_safety_filter(cfg, "off")
    runs = {}
    for avoid in (True, False):
        run = simulate(cfg, sim, RunOptions(collision_avoidance=avoid))
        runs[avoid] = (run, score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m))
    return runs


def test_fleet_sim_writes_the_run_directory_contract(tmp_path):
    out = tmp_path / "run"
    proc = _fleet("sim", str(PAPER), "--out", str(out), "--duration", "6")
    assert proc.returncode == 0, proc.stderr
    with (out / "states.csv").open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    assert header[:9] == ["t", "vehicle", "x", "y", "z", "yaw", "vx", "vy", "vz"]
    assert len(rows) == 8 * (6 * 50 + 1)  # 8 vehicles at 50 Hz, both ends included
    assert {r[1] for r in rows} == {"F1", "F2", "F3", "F4", "L1", "L2", "L3", "L4"}
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) >= CONTRACT_METRICS
    assert metrics["sim_time_s"] == pytest.approx(6.0)
    report = (out / "report.md").read_text()
    for png in (
        "trajectories_3d",
        "trajectories_views",
        "convergence",
        "errors",
        "control",
        "gains",
        "wind",
        "separation",
    ):
        assert (out / f"{png}.png").stat().st_size > 10_000
        assert f"({png}.png)" in report


def test_fleet_sim_rejects_bad_arguments_in_one_line(tmp_path):
    proc = _fleet("sim", str(PAPER), "--out", str(tmp_path / "x"), "--duration", "-3")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    proc = _fleet("sim", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "cannot read" in proc.stderr
    assert not (tmp_path / "x").exists()


def test_with_the_expanded_error_no_pair_comes_closer_than_the_safety_distance(paper, paper_runs):
    cfg, _ = paper
    _, m = paper_runs[True]
    assert m["collisions"] == 0
    assert m["min_separation_m"] >= cfg.fleet.safety_distance_m


def test_without_it_the_followers_paths_cross_below_it(paper, paper_runs):
    cfg, _ = paper
    _, m = paper_runs[False]
    assert m["collisions"] >= 1
    assert m["follower_min_separation_m"] < cfg.fleet.safety_distance_m
    assert m["min_separation_t_s"] < 5.0  # during convergence, as in the paper's Figs. 8a/9a


def test_followers_converge_into_the_leaders_hull_and_stay(paper_runs):
    run, m = paper_runs[True]
    assert m["hull_inside_fraction"] == 1.0
    assert m["containment_error_rms_m"] < 0.02
    rec = run.record
    late = rec.t > 10.0
    f = ~rec.is_leader
    assert np.linalg.norm(rec.error[late][:, f, :3], axis=-1).max() < 0.08
    # Still inside after the switch to the tetrahedron (a 3D hull) and under wind.
    k = int(np.searchsorted(rec.t, 90.0))
    assert (hull_distance(rec.position[k, f], rec.position[k, ~f]) < 0.05).all()


def test_wind_switches_on_at_45_s_and_the_gains_adapt(paper_runs):
    run, _ = paper_runs[True]
    rec = run.record
    before, after = rec.t < 44.9, rec.t > 45.1
    assert np.abs(rec.wind[before]).max() == 0.0
    assert np.linalg.norm(rec.wind[after], axis=-1).mean() > 2.0
    # The z gains rise to meet the gusts (paper Fig. 11) and stay bounded.
    assert rec.gains[after][:, :, 2].mean() > 1.3 * rec.gains[(rec.t > 30) & before][:, :, 2].mean()
    assert rec.gains.max() < 10.0


def test_reduced_plant_runs_the_same_mission(paper):
    cfg, sim = paper
    run = simulate(cfg, sim, RunOptions(plant=PlantKind.REDUCED, duration_s=20.0))
    m = score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m)
    assert m["containment_error_rms_m"] < 0.01 and m["tracking_error_rms_m"] < 0.05


def test_same_seed_same_run_and_another_seed_another_wind(paper):
    import dataclasses

    cfg, sim = paper
    opts = RunOptions(duration_s=50.0)
    a = simulate(cfg, sim, opts).record
    b = simulate(cfg, sim, opts).record
    np.testing.assert_array_equal(a.position, b.position)
    other = dataclasses.replace(sim, wind=dataclasses.replace(sim.wind, seed=7))
    c = simulate(cfg, other, opts).record
    assert not np.allclose(a.wind[-50:], c.wind[-50:])


def test_fleet_compare_writes_comparison_json(tmp_path):
    out = tmp_path / "cmp"
    proc = _fleet("compare", str(PAPER), "--out", str(out), "--duration", "50")
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "comparison.json").read_text())
    for name in ("pid", "asmc", "sgasmc"):
        for key in ("iae", "control_effort", "error_rms"):
            assert np.isfinite(result[name][key]) and result[name][key] > 0
    assert result["sgasmc"]["iae"] < result["asmc"]["iae"]  # paper Fig. 13 vs ASMC
    assert (out / "comparison.png").stat().st_size > 10_000
    assert "| SGASMC |" in (out / "report.md").read_text()


def test_generated_fleets_load_and_fly(tmp_path):
    path = tmp_path / "gen.toml"
    proc = _fleet("new", "--leaders", "4", "--followers", "12", "--out", str(path))
    assert proc.returncode == 0, proc.stderr
    cfg = load_fleet_config(path)
    assert len(cfg.vehicles) == 16
    sim = load_simulation_config(cfg)
    run = simulate(cfg, sim, RunOptions(duration_s=12.0))
    m = score(run.record, cfg, 5.0, 0.05)
    assert np.isfinite(run.record.position).all()
    assert m["collisions"] == 0 and m["containment_error_rms_m"] < 0.05


def test_progress_bar_draws_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = ProgressBar("x", stream=stream)
        bar(50.0, 100.0)
        bar(100.0, 100.0)
        bar.close()
    assert "100.0%" in tty.getvalue() and "#" in tty.getvalue()
    assert pipe.getvalue() == ""


# --- the safety filter (issue 6) -----------------------------------------------------------


def test_filter_off_flies_the_papers_method_unchanged(paper_runs):
    """With [safety] filter = "off" the run is the pre-filter one: the same separations and no
    filter trace in the record. The values are the pre-filter run's, re-recorded once when the
    emulated PX4 gained PX4's take-off ramp (tilt held to MPC_TILTMAX_LND, which paper.toml sets
    to 45°): 0.2621 -> 0.2659 m with the expanded error, 0.1427 -> 0.1560 m without."""
    expected = {True: 0.265892068738415, False: 0.15595403218636872}
    for avoid, (run, m) in paper_runs.items():
        assert m["min_separation_m"] == pytest.approx(expected[avoid], abs=1e-9)
        assert run.safety_filter.value == "off"
        assert not run.record.safety_intervened.any() and not run.record.safety_correction.any()
        assert m["safety_intervention_fraction"] == 0.0


@pytest.fixture(scope="module")
def filtered_runs(paper):
    """paper.toml as shipped (filter on), with and without the expanded error."""
    cfg, sim = paper
    out = {}
    for avoid, duration in ((True, None), (False, 20.0)):
        run = simulate(cfg, sim, RunOptions(collision_avoidance=avoid, duration_s=duration))
        out[avoid] = (run, score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m))
    return out


def test_with_the_filter_the_paper_mission_keeps_its_results(paper_runs, filtered_runs):
    run, m = filtered_runs[True]
    _, off = paper_runs[True]
    assert run.safety_filter.value == "cbf"
    assert m["collisions"] == 0 and m["min_separation_m"] >= 0.25  # safety 0.2 + margin 0.05
    # Issue 12's goals. It cost IAE 7.1 -> 14.2 and 26 % of commands while the filter allowed
    # for every neighbour's command having changed since its one-tick-old state; a fresh state
    # now carries the command in force since (docs/safety.md), and k = (5, 12) lets the
    # tetrahedron's followers onto their points 0.37 m apart (measured: IAE 7.48, 0.7 %).
    assert m["hull_inside_fraction"] == 1.0 and m["containment_error_rms_m"] < 0.01
    assert m["iae"] <= 1.15 * off["iae"]
    assert 0.0 < m["safety_intervention_fraction"] <= 0.05 and m["safety_fallback_samples"] == 0


def test_with_the_filter_even_the_plain_error_keeps_the_safety_distance(paper, filtered_runs):
    cfg, _ = paper
    run, m = filtered_runs[False]
    assert m["collisions"] == 0 and m["min_separation_m"] >= cfg.fleet.safety_distance_m
    early = run.record.t < 5.0
    assert run.record.safety_intervened[early].any()  # the crossing of Figs. 8a/9a was averted


def test_fleet_sim_safety_switch_and_what_the_run_directory_shows(tmp_path):
    on, off = tmp_path / "on", tmp_path / "off"
    proc = _fleet("sim", str(PAPER), "--no-avoidance", "--duration", "6", "--out", str(on))
    assert proc.returncode == 0, proc.stderr
    proc = _fleet(
        "sim", str(PAPER), "--no-avoidance", "--safety", "off", "--duration", "6", "--out", str(off)
    )
    assert proc.returncode == 1, proc.stderr  # the paper's crossing, below the safety distance
    m_on = json.loads((on / "metrics.json").read_text())
    m_off = json.loads((off / "metrics.json").read_text())
    assert (m_on["safety_filter"], m_off["safety_filter"]) == ("cbf", "off")
    assert m_on["safety_intervention_fraction"] > 0 and m_off["safety_intervention_fraction"] == 0
    with (on / "states.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert any(r["safety_intervened"] == "1" and float(r["safety_correction"]) > 0 for r in rows)
    assert (on / "safety.png").stat().st_size > 10_000 and not (off / "safety.png").exists()
    assert "**Safety filter:** cbf" in (on / "report.md").read_text()
    assert "**Safety filter:** off" in (off / "report.md").read_text()
