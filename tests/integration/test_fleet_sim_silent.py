"""Issue 12's last goal: separation under 10 % mesh loss and one silent vehicle.

``[sim] mesh_loss`` gives each vehicle its own safety filter on its own lossy view of the mesh;
``[sim] silent_vehicle`` kills one companion mid-flight (its autopilot flies the last setpoint
for COM_OF_LOSS_T, then PX4's Hold). The paper mission, shortened to 32 s: F1's companion dies
at 16 s, as the lemniscate starts; the formation then sweeps past where it holds.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from companion.config import ConfigError, parse_fleet_config
from companion.control.safety.barrier import silent_reach
from companion.safety_settings import parse_safety_section
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.rundir import score
from sitl_bridge.fleet.sim import RunOptions, simulate
from tests.conftest import PAPER, run_fleet

LOSSY = {"mesh_loss": 0.1, "silent_vehicle": "F1", "silent_from_s": 16.0, "record_hz": 100.0}
DURATION_S = 32.0


def _paper(sim: dict, safety: str = "cbf"):
    raw = tomllib.loads(PAPER.read_text())
    raw.setdefault("sim", {}).update(sim)
    raw.setdefault("safety", {})["filter"] = safety
    config = parse_fleet_config(raw)
    return config, load_simulation_config(config)


def _fly(sim: dict, safety: str = "cbf", duration_s: float = DURATION_S):
    config, simulation = _paper(sim, safety)
    run = simulate(config, simulation, RunOptions(duration_s=duration_s))
    metrics = score(run.record, config, simulation.sim.settle_s, simulation.sim.airborne_altitude_m)
    return config, run.record, metrics


@pytest.fixture(scope="module")
def lossy():
    return _fly(LOSSY)


def test_lossy_mesh_and_a_silent_vehicle_keep_every_pair_apart(lossy):
    config, _, m = lossy
    assert m["collisions"] == 0, m["min_separation_m"]
    assert m["min_separation_m"] >= config.fleet.safety_distance_m, m["min_separation_pair"]
    assert m["safety_fallback_samples"] > 0  # the worst case was reached: the run is not easy


def test_without_the_filter_the_same_run_comes_below_the_safety_distance():
    config, _, m = _fly(LOSSY, safety="off")
    assert m["collisions"] > 0
    assert m["min_separation_m"] < config.fleet.safety_distance_m


def test_the_silent_vehicle_stays_inside_the_ball_its_neighbours_assume(lossy):
    """From its last packet the dead companion's vehicle flies its last setpoint, then holds:
    always within ``silent_reach`` of where it was last heard (docs/safety.md, section 5)."""
    config, record, _ = lossy
    i = config.ids.index("F1")
    k = int(np.argmax(record.t >= LOSSY["silent_from_s"])) - 1  # the last live tick
    age = record.t[k:] - record.t[k]
    speed = np.full_like(age, np.linalg.norm(record.velocity[k, i]))
    push = np.full_like(age, np.linalg.norm(record.command[k, i, :3]))
    reach, _, _ = silent_reach(parse_safety_section(config, exact_ticks=True), age, speed, push)
    moved = np.linalg.norm(record.position[k:, i] - record.position[k, i], axis=1)
    assert (moved <= reach + 1e-3).all(), float((moved - reach).max())
    assert moved[-1] > 0.0 and np.linalg.norm(record.velocity[-1, i]) < 0.05  # it holds
    assert (record.command[k:, i] == record.command[k, i]).all()  # it broadcast nothing new


def test_one_view_per_vehicle_without_loss_is_the_shared_view():
    """A companion dead only after the run and no loss: N filters on N views fly the batched
    run (to the QP's rounding: the solver's last bit differs between call shapes)."""
    _, shared, _ = _fly({}, duration_s=4.0)
    _, views, _ = _fly({"silent_vehicle": "F1", "silent_from_s": 50.0}, duration_s=4.0)
    assert shared.safety_intervened.any()
    assert np.array_equal(shared.safety_intervened, views.safety_intervened)
    assert np.abs(shared.position - views.position).max() < 1e-9
    assert np.abs(shared.command - views.command).max() < 1e-9


@pytest.mark.parametrize(
    ("sim", "message"),
    [
        ({"mesh_loss": 1.5}, "sim.mesh_loss"),
        ({"silent_vehicle": "F9"}, "sim.silent_vehicle"),
        ({"silent_vehicle": "F1", "plant": "reduced"}, 'plant = "six_dof"'),
    ],
)
def test_bad_mesh_settings_are_one_line_errors(sim, message):
    with pytest.raises(ConfigError, match=message) as caught:
        config, simulation = _paper(sim)
        simulate(config, simulation, RunOptions(duration_s=0.1))
    assert "\n" not in str(caught.value)


def test_fleet_check_names_a_bad_silent_vehicle(tmp_path):
    text = PAPER.read_text().replace("[sim]\n", '[sim]\nsilent_vehicle = "X"\n', 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = run_fleet("check", str(path))
    assert proc.returncode != 0
    assert "sim.silent_vehicle" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
