"""A run directory's figures, drawn by worker processes while the run's data is written.

matplotlib costs a run about half a second to import and 0.15-0.45 s of CPU per figure (text
and tick layout, hardly the data), about 3 s for the nine PNGs of ``fleet sim``. Two spawned
workers (:class:`FigureWorkers`) import it while the loop flies, then draw half the figures each
while ``states.csv`` and ``metrics.json`` are written, so nothing recorded waits on a plot and
the figures take about half their CPU time of wall time on two cores. Workers ignore SIGINT: the
command that started them ends them (it closes their stdin).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path

from sitl_bridge.fleet.record import FlightRecord


class FigureError(RuntimeError):
    """A figure worker failed or died; ``fleet`` prints it on one line (data already written)."""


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


class FigureWorkers:
    """Worker processes for :func:`draw`; ``workers=0`` draws in the calling process.

    Each worker is ``python -m sitl_bridge.fleet.figures``: it imports the plots at once, then
    reads pickled (directory, record, jobs) batches on stdin and answers each with the pickled
    outcome on stdout, until its stdin closes. Its own interpreter, not ``multiprocessing``'s
    spawn, so the caller's ``__main__`` is never re-run (a script without a main guard would
    start workers recursively).
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = min(2, os.cpu_count() or 1) if workers is None else workers
        self._procs: list[subprocess.Popen] = []
        self._writers: dict[subprocess.Popen, threading.Thread] = {}
        self._outstanding: dict[subprocess.Popen, int] = {}
        """Batches sent to each worker whose answers were not read yet."""
        self._early: dict[Path, tuple[set[str], list]] = {}
        """Figures :meth:`start` sent before the run's scores existed: names and answers."""

    def __enter__(self) -> FigureWorkers:
        root = str(Path(__file__).resolve().parents[2])
        path = os.environ.get("PYTHONPATH")
        env = {**os.environ, "PYTHONPATH": root if not path else f"{root}{os.pathsep}{path}"}
        for _ in range(self.workers):  # started now: each import runs beside the loop
            self._procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", __name__],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    env=env,
                )
            )
        return self

    def __exit__(self, *exc) -> None:
        for proc in self._procs:
            if self._outstanding.get(proc, 1):
                proc.kill()  # idle (an error came before any figure) or unread: nothing to keep
            if proc in self._writers:
                self._writers[proc].join()
            with contextlib.suppress(OSError):
                proc.stdin.close()  # a worker that answered has exited or is exiting
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        self._procs, self._writers, self._outstanding, self._early = [], {}, {}, {}

    def _send(self, proc: subprocess.Popen, data: bytes) -> None:
        """Write ``data`` to ``proc`` from a thread: a busy worker reads its next batch only when
        it is done with the last, and the caller must not wait for that (after the previous
        write to the same worker, so batches stay whole and in order)."""
        before = self._writers.get(proc)

        def write() -> None:
            if before is not None:
                before.join()
            with contextlib.suppress(OSError, ValueError):  # a worker killed at exit
                proc.stdin.write(data)
                proc.stdin.flush()

        self._writers[proc] = thread = threading.Thread(target=write, daemon=True)
        thread.start()

    def start(self, out: Path, record: FlightRecord, jobs: list[Job]) -> None:
        """Send ``jobs`` now, before the caller scores the run; :meth:`submit_rest` collects
        them (``fleet sim``: everything but the separation plot, which needs the scores)."""
        out.mkdir(parents=True, exist_ok=True)
        self._early[out] = ({name for name, _, _ in jobs}, self.submit(out, record, jobs))

    def submit_rest(self, out: Path, record: FlightRecord, jobs: list[Job]) -> list:
        """:meth:`submit` of the ``jobs`` that :meth:`start` did not send, plus its answers."""
        names, early = self._early.pop(out, (set(), []))
        rest = [job for job in jobs if job[0] not in names]
        if not rest:
            return early
        if all(function == "separation_plot" for _, function, _ in rest):
            record = None  # it draws from its own arguments: no second copy of the record
        return early + self.submit(out, record, rest)

    def submit(self, out: Path, record: FlightRecord, jobs: list[Job]) -> list:
        """Start drawing ``jobs``, one batch per worker; each ``.result()`` is a list of paths
        (in process, drawn only when asked, i.e. after the caller has written its data)."""
        if not self._procs:
            return [_Later(out, record, jobs)]
        batches: list[list[Job]] = [[] for _ in self._procs]
        loads = [0] * len(self._procs)
        for job in sorted(jobs, key=lambda j: -COST.get(j[1], 3)):
            k = loads.index(min(loads))
            batches[k].append(job)
            loads[k] += COST.get(job[1], 3)
        pending = []
        for proc, batch in zip(self._procs, batches, strict=True):
            if batch:
                self._send(proc, pickle.dumps((out, record, batch), pickle.HIGHEST_PROTOCOL))
                self._outstanding[proc] = self._outstanding.get(proc, 0) + 1
                pending.append(_Pending(proc, self._outstanding))
        return pending


class _Later:
    """In-process drawing, done at ``result()``."""

    def __init__(self, out: Path, record: FlightRecord, jobs: list[Job]) -> None:
        self._args = out, record, jobs

    def result(self) -> list[Path]:
        return draw(*self._args)


class _Pending:
    """A worker's answer, read at ``result()``."""

    def __init__(self, proc: subprocess.Popen, outstanding: dict) -> None:
        self._proc, self._outstanding = proc, outstanding

    def result(self) -> list[Path]:
        try:
            ok, value = pickle.load(self._proc.stdout)
        except (EOFError, pickle.UnpicklingError):
            raise FigureError(f"figure worker exited ({self._proc.wait()})") from None
        self._outstanding[self._proc] -= 1
        if not ok:
            raise FigureError(f"figures: {value}")
        return value


def _serve() -> None:
    """A worker: plots imported first, then batches from stdin, each outcome to stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from sitl_bridge.fleet import plots  # noqa: F401

    while True:
        try:
            out, record, jobs = pickle.load(sys.stdin.buffer)
        except EOFError:
            return  # the command is done (or ended before any figure: an error, Ctrl-C)
        try:
            answer = (True, draw(out, record, jobs))
        except Exception as exc:  # one line back to the command, which raises it
            answer = (False, f"{type(exc).__name__}: {exc}")
        pickle.dump(answer, sys.stdout.buffer)
        sys.stdout.buffer.flush()


if __name__ == "__main__":
    _serve()
