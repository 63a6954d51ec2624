"""`fleet tune` on a real dask.distributed cluster, and flying what it found with `fleet sim`.

The cluster (a scheduler and two worker processes, used only through its address) is the
``dask_scheduler`` fixture of tests/integration/conftest.py, shut down whatever happens. Tiny
budget, short scenarios: it checks the machinery, not the gains.
"""

from __future__ import annotations

import csv
import json
import tomllib

import pytest

from companion.config import parse_fleet_config
from sitl_bridge.fleet.tune.space import SPACES, merged
from tests.conftest import PAPER, run_fleet

TRIALS = 4
SECONDS = "3"


@pytest.fixture(scope="module")
def tuned(dask_scheduler, tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    proc = run_fleet(
        "tune", PAPER, "--law", "sgasmc", "--trials", TRIALS, "--draws", "1",
        "--duration", SECONDS, "--mission-duration", SECONDS, "--max-saturation", "0.5",
        "--scheduler", dask_scheduler, "--out", out, timeout=600,
    )  # fmt: skip
    return proc, out


def test_the_study_runs_every_trial_on_the_cluster_and_keeps_its_history(tuned, dask_scheduler):
    proc, out = tuned
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"]["scheduler"] == dask_scheduler and summary["study"]["workers"] == 2
    assert summary["completed"] == TRIALS and summary["failed"] == 0
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert sorted(int(r["number"]) for r in rows) == list(range(TRIALS))
    first = next(r for r in rows if r["number"] == "0")
    assert (float(first["lambda"]), float(first["alpha"]), float(first["beta"])) == (3, 4, 0.125)
    for row in rows:  # every trial flew both scenarios for real
        assert float(row["iae_mission"]) > 0 and float(row["iae_draw-0"]) > 0
    assert len({row["alpha"] for row in rows}) == TRIALS  # TPE asked distinct points
    assert (out / "pareto.png").stat().st_size > 5000


def test_the_best_trial_is_feasible_and_no_feasible_trial_beats_it(tuned):
    _, out = tuned
    summary = json.loads((out / "summary.json").read_text())
    top = summary["best"]
    assert top["feasible"] and top["min_separation_m"] >= 0.2
    assert top["saturated_fraction"] <= 0.5 and all(c <= 0 for c in top["constraints"])
    trials = json.loads((out / "history.json").read_text())["trials"]
    assert len(trials) == TRIALS
    assert all(t["iae"] >= top["iae"] for t in trials if t.get("feasible"))


def test_the_fragment_merges_into_the_fleet_file_and_fleet_sim_reproduces_its_score(
    tuned, tmp_path
):
    _, out = tuned
    top = json.loads((out / "summary.json").read_text())["best"]
    fragment = tomllib.loads((out / "best.fragment.toml").read_text())
    assert set(fragment["controller"]["sgasmc"]) | {"lambda"} == {p.key for p in SPACES["sgasmc"]}
    paper = tomllib.loads(PAPER.read_text())
    config = parse_fleet_config(merged(paper, fragment))
    assert config.controller.sgasmc.alpha == top["params"]["alpha"]
    assert config.controller.sliding_lambda == (top["params"]["lambda"],) * 4
    assert tomllib.loads((out / "best.toml").read_text()) == merged(paper, fragment)
    proc = run_fleet("sim", out / "best.toml", "--duration", SECONDS, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["controller"] == "sgasmc"
    assert metrics["iae"] == top["scenarios"]["mission"]["iae"]  # the same run, bit for bit


def test_bad_tune_arguments_fail_in_one_line_and_write_nothing(tmp_path):
    out = tmp_path / "x"
    for args, fragment in (
        (["--law", "pid", "--trials", "0"], "--trials: must be >= 1"),
        (["--law", "lqr", "--trials", "2"], "--law: invalid choice"),
        (["--law", "pid", "--trials", "2", "--max-saturation", "1.5"], "share in (0, 1]"),
        (["--law", "pid", "--trials", "2", "--workers", "2", "--scheduler", "x"], "not allowed"),
        (["--law", "pid", "--trials", "2", "--scheduler", "tcp://127.0.0.1:9"], "cannot connect"),
    ):
        proc = run_fleet("tune", PAPER, "--out", out, *args, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], proc.stderr
        assert not out.exists()
