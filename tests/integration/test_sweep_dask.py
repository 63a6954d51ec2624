"""`fleet sweep` on a real dask.distributed cluster, and replaying its runs with `fleet sim`.

The cluster (a scheduler and two worker processes, used only through its address) is the
``dask_scheduler`` fixture of tests/integration/conftest.py, shut down whatever happens.
"""

from __future__ import annotations

import json

import pytest

from tests.conftest import PAPER, run_fleet

DURATION = "6"


_fleet = run_fleet


@pytest.fixture(scope="module")
def swept(dask_scheduler, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    proc = _fleet(
        "sweep", str(PAPER), "--runs", "2", "--duration", DURATION, "--out", str(out),
        "--scheduler", dask_scheduler,
    )  # fmt: skip
    return proc, out


def test_a_sweep_runs_every_arm_of_every_draw_on_the_cluster(swept, dask_scheduler):
    proc, out = swept
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "sweep.json").read_text())
    assert set(result["arms"]) == {"plain", "expanded", "filtered"}
    for arm in result["arms"].values():
        assert arm["runs"] == 2 and arm["errors"] == 0
        assert set(arm) >= {
            "collisions",
            "collision_rate",
            "collision_rate_ci95",
            "min_separation_m",
            "containment_error_rms_m",
            "tracking_error_rms_m",
            "converge_time_s",
            "safety_intervention_fraction",
        }
    assert result["arms"]["filtered"]["collisions"] == 0
    assert result["arms"]["filtered"]["safety_intervention_fraction"]["mean"] > 0
    assert result["arms"]["expanded"]["safety_intervention_fraction"]["mean"] == 0
    assert len(result["runs"]) == 6 and result["sweep"]["scheduler"] == dask_scheduler
    for run in result["runs"]:
        assert (out / run["config"]).is_file() and run["min_separation_m"] > 0
    for name in ("report.md", "min_separation.png", "error_vs_intervention.png"):
        assert (out / name).stat().st_size > 1000
    assert "Clopper-Pearson" in (out / "report.md").read_text()


@pytest.mark.parametrize("arm", ["plain", "filtered"])
def test_a_saved_run_replays_with_fleet_sim_to_the_same_min_separation(swept, arm, tmp_path):
    _, out = swept
    run = next(r for r in json.loads((out / "sweep.json").read_text())["runs"] if r["arm"] == arm)
    replay = _fleet("sim", str(out / run["config"]), "--duration", DURATION, "--out", str(tmp_path))
    assert replay.returncode in (0, 1), replay.stderr  # 1 = the run had a pair-event
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["min_separation_m"] == run["min_separation_m"]
    assert metrics["safety_filter"] == ("cbf" if arm == "filtered" else "off")


def test_bad_sweep_arguments_fail_in_one_line(tmp_path):
    for args, fragment in (
        (["--runs", "0"], "--runs: must be >= 1"),
        (["--runs", "1", "--workers", "0"], "--workers: must be >= 1"),
        (["--runs", "1", "--scheduler", "tcp://127.0.0.1:9"], "cannot connect"),
    ):
        proc = _fleet("sweep", str(PAPER), "--out", str(tmp_path / "x"), *args, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], proc.stderr
