"""``fleet sweep``: a Monte Carlo study of separation, flown on Dask.

Each draw (random initial positions, wind and optionally graph, see ``[safety.sweep]``) is flown
by three arms: the plain containment error, the paper's expanded error and the expanded error with
the safety filter. Every run's fleet file is written under ``DIR/runs/`` before anything flies, so
each can be replayed with ``fleet sim``. Runs go to a ``LocalCluster`` of worker processes, or to
an existing scheduler (``--scheduler``) so a lab can spread a sweep over machines that have
quadfleet installed; workers receive file text, so they need no shared disk.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import tempfile
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from companion.config import ConfigError, load_fleet_config
from companion.safety_settings import parse_safety_section
from sitl_bridge.fleet.progress import ProgressBar
from sitl_bridge.fleet.rundir import _jsonable
from sitl_bridge.fleet.sweep.config import SweepSettings, parse_sweep_section
from sitl_bridge.fleet.sweep.draw import ARMS, arm_table, draw_scenario
from sitl_bridge.fleet.sweep.report import write_outputs
from sitl_bridge.fleet.sweep.run import run_one
from sitl_bridge.fleet.sweep.stats import arm_summary, paired_costs
from sitl_bridge.toml_write import dumps


class RunCounter(ProgressBar):
    """The progress bar counting runs instead of simulated seconds."""

    redraw_s = 0.2

    def describe(self, done: float, total: float, frac: float, now: float) -> str:
        minutes = max(now - self._start, 1e-9) / 60.0
        return f"{done:.0f} / {total:.0f} runs  ({done / minutes:5.1f} runs/min)"


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator:
    """A client of ``scheduler``, or of a local cluster of ``workers`` processes (closed after)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    count = workers or os.cpu_count() or 1
    with (
        tempfile.TemporaryDirectory(prefix="fleet-sweep-") as scratch,
        LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # a free port: never clash with other clusters
            silence_logs=logging.ERROR,
            local_directory=scratch,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def plan_runs(config_path: Path, runs: int, out: Path):
    """Write every run's fleet file; -> (config, settings, jobs [(draw, arm, relpath, text)])."""
    config = load_fleet_config(config_path)
    parse_safety_section(config)
    settings = parse_sweep_section(config)
    raw = tomllib.loads(Path(config_path).read_text(encoding="utf-8"))
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jobs = []
    for k in range(runs):
        draw = draw_scenario(config, settings, k)
        for arm in ARMS:
            rel = f"runs/{k:05d}-{arm}.toml"
            header = (
                f"fleet sweep of {config_path}: draw {k}, arm {arm!r} (generated; do not edit)\n"
                f"replay: fleet sim {out / rel} --duration {{duration}} --out DIR"
            )
            jobs.append([k, arm, rel, dumps(arm_table(raw, draw, arm), header)])
    return config, settings, jobs


def run_sweep(
    config_path: Path,
    runs: int,
    out: Path,
    *,
    duration_s: float | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: ProgressBar | None = None,
    command: str | None = None,
) -> dict:
    """Plan, fly and score a sweep; writes ``sweep.json``, ``report.md`` and plots under ``out``."""
    out = Path(out)
    config, settings, jobs = plan_runs(Path(config_path), runs, out)
    duration = float(duration_s if duration_s is not None else settings.duration_s)
    for job in jobs:
        job[3] = job[3].replace("{duration}", repr(duration))
        (out / job[2]).write_text(job[3], encoding="utf-8")
    bar = progress or RunCounter("fleet sweep")
    start = time.perf_counter()
    results = _fly(jobs, duration, settings, scheduler, workers, bar)
    wall = time.perf_counter() - start
    bar.close()
    summary = summarise(config, settings, jobs, results, duration)
    summary["sweep"].update(
        {
            "command": command,
            "scheduler": scheduler or "local",
            "workers": _worker_count(scheduler, workers),
            "wall_time_s": wall,
            "runs_per_minute": len(jobs) / wall * 60.0,
            "machine": f"{platform.node()} ({platform.machine()}, {os.cpu_count()} CPUs, "
            f"Python {platform.python_version()})",
        }
    )
    (out / "sweep.json").write_text(json.dumps(_jsonable(summary), indent=1) + "\n")
    write_outputs(out, summary, config.fleet.safety_distance_m)
    return summary


def _worker_count(scheduler, workers):
    return None if scheduler else (workers or os.cpu_count() or 1)


def _fly(jobs, duration, settings: SweepSettings, scheduler, workers, bar) -> list[dict]:
    from dask.distributed import as_completed

    results: list[dict | None] = [None] * len(jobs)
    with dask_client(scheduler, workers) as client:
        futures = client.map(
            run_one,
            [job[3] for job in jobs],
            [duration] * len(jobs),
            [settings.converge_tolerance_m] * len(jobs),
            pure=False,
        )
        index = {f.key: k for k, f in enumerate(futures)}
        for done, future in enumerate(as_completed(futures), start=1):
            results[index[future.key]] = future.result()
            future.release()
            bar(done, len(jobs))
    return results  # type: ignore[return-value]


def summarise(config, settings: SweepSettings, jobs, results, duration) -> dict:
    by_draw: dict[int, dict[str, dict]] = {}
    runs = []
    for (draw, arm, rel, _), result in zip(jobs, results, strict=True):
        by_draw.setdefault(draw, {})[arm] = result
        runs.append({"draw": draw, "arm": arm, "config": rel, **result})
    safety_m = config.fleet.safety_distance_m
    arms = {arm: arm_summary([r for r in runs if r["arm"] == arm], safety_m) for arm in ARMS}
    return {
        "arms": arms,
        "runs": runs,
        "filter_cost_vs_expanded": paired_costs(by_draw, "filtered", "expanded"),
        "draws": {
            "count": len(by_draw),
            "duration_s": duration,
            "safety_distance_m": safety_m,
            **{k: _jsonable(v) for k, v in vars(settings).items() if k != "duration_s"},
            "topology": settings.topology.value,
            "start": "every vehicle on the ground (z = 0), fleet file's mission and gains",
        },
        "sweep": {"config": str(config.source)},
    }
