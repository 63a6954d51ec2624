"""The run directory's figures drawn by worker processes: the same files as drawn in process,
and a figure that fails loses nothing recorded."""

from __future__ import annotations

import pytest

from companion.config import load_fleet_config
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet import figures as figures_module
from sitl_bridge.fleet.figures import FigureError, FigureWorkers, draw
from sitl_bridge.fleet.rundir import score, write_run
from sitl_bridge.fleet.sim import RunOptions, simulate
from tests.conftest import PAPER


@pytest.fixture(scope="module")
def short_run():
    cfg = load_fleet_config(PAPER)
    sim = load_simulation_config(cfg)
    run = simulate(cfg, sim, RunOptions(duration_s=3.0))
    return cfg, sim, run


def _write(out, short_run, workers, early=False):
    cfg, sim, run = short_run
    with FigureWorkers(workers) as figures:
        if early:  # as fleet sim does: all but the separation plot before the scores exist
            jobs = figures_module.run_figures(run.record, cfg.fleet.safety_distance_m, True, None)
            figures.start(out, run.record, jobs)
        metrics = score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m)
        details = {"safety_filter": run.safety_filter.value, "sim_time_s": run.sim_time_s}
        return write_run(out, cfg, run.record, metrics, title="t", details=details, figures=figures)


def test_workers_draw_the_same_files_as_the_calling_process_also_when_started_early(
    tmp_path, short_run
):
    _write(tmp_path / "here", short_run, 0)
    _write(tmp_path / "workers", short_run, 2)
    _write(tmp_path / "early", short_run, 2, early=True)
    here = sorted(p.name for p in (tmp_path / "here").iterdir())
    assert "safety.png" in here and "separation.png" in here and len(here) == 12
    for other in ("workers", "early"):
        assert sorted(p.name for p in (tmp_path / other).iterdir()) == here
        for name in here:
            a, b = (tmp_path / d / name for d in ("here", other))
            assert a.read_bytes() == b.read_bytes(), (other, name)


def test_a_figure_that_fails_loses_nothing_recorded(tmp_path, short_run, monkeypatch):
    real = figures_module.run_figures

    def with_a_broken_one(*args):
        return [*real(*args), ("broken.png", "no_such_plot", {})]

    monkeypatch.setattr("sitl_bridge.fleet.rundir.run_figures", with_a_broken_one)
    with pytest.raises(AttributeError, match="no_such_plot"):
        _write(tmp_path / "run", short_run, 0)
    assert (tmp_path / "run" / "states.csv").stat().st_size > 0
    assert (tmp_path / "run" / "metrics.json").stat().st_size > 0


def test_draw_in_process_returns_each_path(tmp_path, short_run):
    _, _, run = short_run
    paths = draw(tmp_path, run.record, [("control.png", "control_norms", {})])
    assert paths == [tmp_path / "control.png"] and paths[0].stat().st_size > 10_000


def test_a_worker_that_fails_says_why_and_every_worker_is_gone_after(tmp_path, short_run):
    _, _, run = short_run
    with FigureWorkers(1) as figures:
        procs = list(figures._procs)
        (pending,) = figures.submit(tmp_path, run.record, [("x.png", "no_such_plot", {})])
        with pytest.raises(FigureError, match=r"AttributeError.*no_such_plot"):
            pending.result()
    assert all(p.poll() is not None for p in procs)


def test_idle_workers_end_with_the_command_even_mid_import(tmp_path):
    with FigureWorkers(2) as figures:
        procs = list(figures._procs)
    assert len(procs) == 2 and all(p.poll() is not None for p in procs)
