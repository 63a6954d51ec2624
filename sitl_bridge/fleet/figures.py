"""A run directory's figures, drawn by worker processes while the run's data is written.

matplotlib costs a run about half a second to import and 0.15-0.45 s of CPU per figure (text
and tick layout, hardly the data), about 3 s for the nine PNGs of ``fleet sim``. Two spawned
workers (:class:`FigureWorkers`) import it while the loop flies, then draw half the figures each
while ``states.csv`` and ``metrics.json`` are written, so nothing recorded waits on a plot and
the figures take about half their CPU time of wall time on two cores. Workers ignore SIGINT: the
command that started them shuts them down.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from sitl_bridge.fleet.record import FlightRecord

Job = tuple[str, str, dict]
"""(file name, function of :mod:`sitl_bridge.fleet.plots`, its keyword arguments)."""

COST = {
    "trajectories_3d": 3,
    "trajectories_views": 4,
    "convergence": 4,
    "error_norms": 4,
    "control_norms": 2,
    "adaptive_gains": 5,
    "wind_profile": 3,
    "safety_interventions": 2,
    "separation_plot": 2,
}
"""Relative CPU cost of each figure (measured on the paper run), to split them evenly."""


def run_figures(record: FlightRecord, safety_m: float, filtered: bool, series) -> list[Job]:
    """Every figure of a run directory, in the order ``report.md`` lists them."""
    jobs: list[Job] = [
        ("trajectories_3d.png", "trajectories_3d", {}),
        ("trajectories_views.png", "trajectories_views", {}),
        ("convergence.png", "convergence", {"safety_m": safety_m}),
        ("errors.png", "error_norms", {}),
        ("control.png", "control_norms", {}),
        ("gains.png", "adaptive_gains", {}),
        ("wind.png", "wind_profile", {}),
    ]
    if filtered:
        jobs.append(("safety.png", "safety_interventions", {}))
    if series is not None:
        kwargs = {"t": record.t, "min_pair": series, "safety_m": safety_m}
        jobs.append(("separation.png", "separation_plot", kwargs))
    return jobs


def draw(out: Path, record: FlightRecord, jobs: list[Job]) -> list[Path]:
    """Draw ``jobs`` into ``out`` in this process."""
    from sitl_bridge.fleet import plots

    paths = []
    for name, function, kwargs in jobs:
        if function == "separation_plot":
            paths.append(plots.separation_plot(path=out / name, **kwargs))
        else:
            paths.append(getattr(plots, function)(record, out / name, **kwargs))
    return paths


def _warm() -> None:
    """A worker's start: matplotlib and the plots imported before any job arrives."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from sitl_bridge.fleet import plots  # noqa: F401


class FigureWorkers:
    """Worker processes for :func:`draw`; ``workers=0`` draws in the calling process."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = min(2, os.cpu_count() or 1) if workers is None else workers
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> FigureWorkers:
        if self.workers > 0:
            context = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_warm)
            for _ in range(self.workers):  # start them now: each import runs beside the loop
                self._pool.submit(os.getpid)
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def submit(self, out: Path, record: FlightRecord, jobs: list[Job]) -> list:
        """Start drawing ``jobs``, one batch per worker; each ``.result()`` is a list of paths
        (in process, drawn only when asked, i.e. after the caller has written its data)."""
        if self._pool is None:
            return [_Later(out, record, jobs)]
        batches: list[list[Job]] = [[] for _ in range(self.workers)]
        loads = [0] * self.workers
        for job in sorted(jobs, key=lambda j: -COST.get(j[1], 3)):
            k = loads.index(min(loads))
            batches[k].append(job)
            loads[k] += COST.get(job[1], 3)
        return [self._pool.submit(draw, out, record, b) for b in batches if b]


class _Later:
    """In-process drawing, done at ``result()``."""

    def __init__(self, out: Path, record: FlightRecord, jobs: list[Job]) -> None:
        self._args = out, record, jobs

    def result(self) -> list[Path]:
        return draw(*self._args)
