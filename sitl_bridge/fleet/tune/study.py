"""The driver of ``fleet tune``: an Optuna ask-and-tell loop whose runs are Dask futures.

The study lives in this process; workers receive fleet-file text and fly it with the sweep's
``run_one``, exactly as in ``fleet sweep``, so a cluster that runs sweeps runs tuning unchanged
(no Optuna, storage or shared disk on the workers). One trial is one future per scenario; as many
trials as there are workers are kept in flight, and TPE's constant liar keeps them apart.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from companion.config import ControllerKind
from sitl_bridge.fleet.progress import ProgressBar
from sitl_bridge.fleet.sweep.run import run_one
from sitl_bridge.fleet.sweep.study import dask_client
from sitl_bridge.fleet.tune import report, space
from sitl_bridge.fleet.tune.objective import CONSTRAINTS, Limits, score
from sitl_bridge.fleet.tune.scenarios import Plan


@dataclass(frozen=True)
class TuneOptions:
    """How one study runs."""

    law: ControllerKind
    """The law whose gains are searched."""
    trials: int
    """Budget: trials asked of Optuna, the fleet file's current gains first."""
    limits: Limits
    """The constraints every trial is held to."""
    seed: int = 0
    """Seed of the TPE sampler."""
    scheduler: str | None = None
    """Address of a running Dask scheduler (None: a LocalCluster)."""
    workers: int | None = None
    """LocalCluster worker processes (None: the CPU count)."""
    command: str | None = None
    """The command line, for the report."""


class TrialCounter(ProgressBar):
    """The progress bar counting trials."""

    redraw_s = 0.5

    def describe(self, done: float, total: float, frac: float, now: float) -> str:
        minutes = max(now - self._start, 1e-9) / 60.0
        return f"{done:.0f} / {total:.0f} trials  ({done / minutes:5.2f} trials/min)"


def make_study(law: ControllerKind, seed: int):
    """A TPE study whose sampler reads the constraints each trial sets (Optuna >= 5)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with warnings.catch_warnings():  # multivariate and constant_liar are marked experimental
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)
    return optuna.create_study(direction="minimize", sampler=sampler, study_name=law.value)


def run_tune(plan: Plan, opts: TuneOptions, out: Path, progress: ProgressBar | None = None) -> dict:
    """Run the study; writes the history after every trial and the outputs at the end."""
    study = make_study(opts.law, opts.seed)
    study.enqueue_trial(space.current(plan.config, opts.law))
    bar = progress or TrialCounter(f"fleet tune {opts.law.value}")
    start = time.perf_counter()
    history: list[dict] = []
    with dask_client(opts.scheduler, opts.workers) as client:
        out.mkdir(parents=True, exist_ok=True)
        workers = len(client.scheduler_info().get("workers", {})) or 1
        meta = report.study_meta(plan, opts, workers)
        for entry in _optimise(client, study, plan, opts, workers):
            history.append(entry)
            meta["wall_time_s"] = time.perf_counter() - start
            report.write_history(out, history, meta)
            bar(len(history), opts.trials)
    bar.close()
    return report.write_outputs(out, plan, opts.law, history, meta)


def _optimise(client, study, plan: Plan, opts: TuneOptions, in_flight: int):
    """Yield each trial's history entry as it completes, keeping ``in_flight`` trials running."""
    from dask.distributed import as_completed

    names = [s.name for s in plan.scenarios]
    durations = [s.duration_s for s in plan.scenarios]
    stream = as_completed()
    running: dict[int, list] = {}  # trial number -> [trial, params, results]
    keys: dict[str, tuple[int, int]] = {}  # future key -> (trial number, scenario index)

    def launch() -> None:
        trial = study.ask()
        params = space.suggest(trial, opts.law)
        texts = plan.texts(space.fragment(opts.law, params))
        tol = [plan.converge_tolerance_m] * len(texts)
        futures = client.map(run_one, texts, durations, tol, pure=False)
        running[trial.number] = [trial, params, [None] * len(texts)]
        for k, future in enumerate(futures):
            keys[future.key] = (trial.number, k)
            stream.add(future)

    for _ in range(min(in_flight, opts.trials)):
        launch()
    asked = len(running)
    for future in stream:
        number, k = keys.pop(future.key)
        trial, params, results = running[number]
        try:
            results[k] = future.result()
        except Exception as exc:  # a lost worker fails this trial, not the study
            results[k] = {"error": f"{type(exc).__name__}: {exc}"}
        future.release()
        if any(r is None for r in results):
            continue
        del running[number]
        yield _tell(study, trial, params, score(names, results, opts.limits))
        if asked < opts.trials:
            launch()
            asked += 1


def _tell(study, trial, params: dict, scored: dict) -> dict:
    import optuna

    entry = {"number": trial.number, "params": params, **scored}
    if "error" in scored:
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
        entry["state"] = "FAIL"
        return entry
    for name, value in zip(CONSTRAINTS, scored["constraints"], strict=True):
        trial.set_constraint(name, value)  # TPE ranks infeasible trials below feasible ones
    study.tell(trial, scored["iae"])
    entry["state"] = "COMPLETE"
    return entry
