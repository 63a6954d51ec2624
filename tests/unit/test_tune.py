"""The pieces of ``fleet tune``: search spaces, fragments, scenarios, scores and the history."""

from __future__ import annotations

import copy
import csv
import json
import math
import tomllib

import numpy as np
import optuna
import pytest

from companion.config import ConfigError, ControllerKind, load_fleet_config, parse_fleet_config
from sitl_bridge.fleet.sweep.config import parse_sweep_section
from sitl_bridge.fleet.sweep.draw import draw_scenario
from sitl_bridge.fleet.tune import report, space
from sitl_bridge.fleet.tune.objective import Limits, best, pareto, score
from sitl_bridge.fleet.tune.scenarios import plan
from sitl_bridge.fleet.tune.study import _tell, make_study
from tests.conftest import PAPER

LAWS = list(ControllerKind)
LIMITS = Limits(safety_distance_m=0.2, max_saturation=0.2)


def _raw() -> dict:
    return tomllib.loads(PAPER.read_text(encoding="utf-8"))


@pytest.mark.parametrize("law", LAWS)
def test_every_suggested_point_lies_in_its_space_and_loads_as_a_fleet_file(law):
    study = make_study(law, seed=3)
    bounds = {p.key: p for p in space.SPACES[law]}
    for _ in range(20):
        trial = study.ask()
        params = space.suggest(trial, law)
        assert set(params) == set(bounds)
        for key, value in params.items():
            assert bounds[key].low <= value <= bounds[key].high
        config = parse_fleet_config(space.merged(_raw(), space.fragment(law, params)))
        assert config.controller.kind is law
        assert config.controller.sliding_lambda == (params["lambda"],) * 4
        gains = getattr(config.controller, law.value)
        for key, value in params.items():
            if key != "lambda":
                assert getattr(gains, key) == value
        study.tell(trial, 1.0)


@pytest.mark.parametrize("law", LAWS)
def test_the_first_trial_is_the_fleet_files_own_gains(law):
    config = load_fleet_config(PAPER)
    own = space.current(config, law)
    assert own["lambda"] == 3.0
    gains = getattr(config.controller, law.value)
    assert all(own[k] == getattr(gains, k) for k in own if k != "lambda")
    study = make_study(law, seed=0)
    study.enqueue_trial(own)
    assert space.suggest(study.ask(), law) == own


def test_a_fragment_names_only_searched_parameters_and_merging_keeps_the_rest():
    with pytest.raises(ConfigError, match="not a searched parameter"):
        space.fragment(ControllerKind.SGASMC, {"lambda": 2.0, "alpha": 1.0, "kp": 3.0})
    raw = _raw()
    before = copy.deepcopy(raw)
    out = space.merged(raw, {"controller": {"sgasmc": {"alpha": 9.0}}})
    assert raw == before  # not modified in place
    assert out["controller"]["sgasmc"] == {"alpha": 9.0, "beta": 0.125, "k0": 0.0}
    assert out["controller"]["pid"] == raw["controller"]["pid"]
    assert out["vehicles"] == raw["vehicles"]


@pytest.mark.parametrize("safety", ["cbf", "off"])
def test_every_trial_flies_the_mission_and_the_sweeps_own_draws(safety):
    p = plan(PAPER, 3, safety=safety, draw_duration_s=7.0)
    config = load_fleet_config(PAPER)
    settings = parse_sweep_section(config)
    assert [s.name for s in p.scenarios] == ["mission", "draw-0", "draw-1", "draw-2"]
    assert [s.duration_s for s in p.scenarios] == [100.0, 7.0, 7.0, 7.0]
    patch = space.fragment(ControllerKind.PID, {"lambda": 2.0, "kp": 5.0, "ki": 1.0, "kd": 0.0})
    texts = p.texts(patch)
    for k, text in enumerate(texts):
        table = tomllib.loads(text)
        assert table["safety"]["filter"] == safety
        assert table["controller"]["kind"] == "pid" and table["controller"]["pid"]["kp"] == 5.0
        if k == 0:
            assert table["vehicles"] == _raw()["vehicles"]  # the mission as written
            continue
        draw = draw_scenario(config, settings, k - 1)
        initial = np.array([v["initial"] for v in table["vehicles"]])
        assert np.array_equal(initial, draw.initial)
        assert table["wind"]["seed"] == draw.wind["seed"]
    assert p.texts(patch) == texts  # the same scenarios for every trial


def _run(iae=2.0, sep=0.3, sat=0.05, effort=10.0) -> dict:
    return {
        "iae": iae,
        "control_effort": effort,
        "min_separation_m": sep,
        "saturated_fraction": sat,
    }


def test_a_trial_is_feasible_only_when_every_scenario_keeps_both_constraints():
    ok = score(["a", "b"], [_run(iae=1.0), _run(iae=3.0)], LIMITS)
    assert ok["feasible"] and ok["iae"] == 2.0
    assert ok["constraints"] == pytest.approx([0.2 - 0.3, 0.05 - 0.2])
    close = score(["a", "b"], [_run(), _run(sep=0.19)], LIMITS)
    assert not close["feasible"] and close["constraints"][0] == pytest.approx(0.01)
    saturated = score(["a", "b"], [_run(sat=0.21), _run()], LIMITS)
    assert not saturated["feasible"] and saturated["constraints"][1] == pytest.approx(0.01)
    alone = score(["a"], [_run(sep=None)], LIMITS)  # never two airborne at once
    assert alone["feasible"] and math.isinf(alone["min_separation_m"])
    failed = score(["a", "b"], [_run(), {"error": "ValueError: x"}], LIMITS)
    assert failed == {"error": "b: ValueError: x"}


def test_the_best_trial_is_the_lowest_feasible_iae_and_the_front_is_non_dominated():
    history = [
        {"number": 0, "iae": 1.0, "control_effort": 5.0, "feasible": False},
        {"number": 1, "iae": 3.0, "control_effort": 4.0, "feasible": True},
        {"number": 2, "iae": 2.0, "control_effort": 6.0, "feasible": True},
        {"number": 3, "iae": 2.5, "control_effort": 7.0, "feasible": True},
        {"number": 4, "state": "FAIL", "error": "x"},
    ]
    assert best(history)["number"] == 2
    assert [h["number"] for h in pareto(history)] == [1, 2]
    assert best(history[:1]) is None


def test_told_constraints_reach_optuna_and_a_failed_trial_is_marked_failed():
    law = ControllerKind.SGASMC
    study = make_study(law, seed=1)
    entries = []
    for runs in ([_run()], [_run(sep=0.1)], [{"error": "RuntimeError: boom"}]):
        trial = study.ask()
        params = space.suggest(trial, law)
        entries.append(_tell(study, trial, params, score(["mission"], runs, LIMITS)))
    states = [t.state for t in study.trials]
    assert states[:2] == [optuna.trial.TrialState.COMPLETE] * 2
    assert states[2] == optuna.trial.TrialState.FAIL
    assert (
        study.trials[0].constraints["separation"] <= 0 < study.trials[1].constraints["separation"]
    )
    assert [e["state"] for e in entries] == ["COMPLETE", "COMPLETE", "FAIL"]


def test_the_history_has_one_row_per_trial_with_its_parameters(tmp_path):
    law = ControllerKind.PID
    p = plan(PAPER, 1, draw_duration_s=5.0)
    history = []
    for k in range(3):
        params = {"lambda": 1.0 + k, "kp": 2.0, "ki": 1.0, "kd": 0.1}
        scored = score(["mission", "draw-0"], [_run(iae=k + 1.0), _run(iae=k + 2.0)], LIMITS)
        history.append({"number": k, "params": params, "state": "COMPLETE", **scored})
    meta = {
        "space": [vars(x) for x in space.SPACES[law]],
        "scenarios": [{"name": s.name, "duration_s": s.duration_s} for s in p.scenarios],
    }
    report.write_history(tmp_path, history, meta)
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert len(rows) == 3 and [float(r["lambda"]) for r in rows] == [1.0, 2.0, 3.0]
    assert [float(r["iae_draw-0"]) for r in rows] == [2.0, 3.0, 4.0]
    assert len(json.loads((tmp_path / "history.json").read_text())["trials"]) == 3
