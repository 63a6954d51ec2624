"""``fleet new`` writes files every command accepts, short missions included.

A short ``--duration`` once wrote a take-off longer than the time before the figure started,
which ``fleet check``/``sim``/``sitl`` and the companions then refused. Here each generated file
goes through the loader paths of ``fleet sitl`` (its start checks, the bridge's simulation
settings, every companion's pre-socket checks) without flying.
"""

from __future__ import annotations

import pytest

from companion.app import CompanionOptions, build_companion
from companion.config import load_fleet_config
from companion.control import mission as m
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.generator import MIN_DURATION_S, generate
from sitl_bridge.fleet.sitl.start import mission_offset_s


@pytest.mark.parametrize("duration", [MIN_DURATION_S, 3.0, 7.3333333, 8.0, 12.0, 15.9, 60.0])
@pytest.mark.parametrize("size", [(1, 0), (4, 4)])
def test_generated_file_loads_everywhere_fleet_sitl_loads_it(tmp_path, duration, size):
    path = tmp_path / "gen.toml"
    path.write_text(generate(*size, duration_s=duration))
    config = load_fleet_config(path)
    mission_offset_s(config)  # fleet sitl's start check (bridge autopilots)
    load_simulation_config(config)  # what sitl-bridge and fleet sim read
    for vehicle in config.vehicles:
        build_companion(CompanionOptions(path, vehicle.id, lockstep=True))
    sec = config.mission
    assert sec.duration_s == pytest.approx(duration, rel=1e-5)
    figure = next(s for s in sec.segments if isinstance(s, m.Lemniscate))
    assert figure.ramp_s > 0.0  # the figure is flown, not squeezed to nothing
    last = sec.formations[-1]
    assert last.start_s + last.transition_s <= sec.duration_s  # the switch completes


@pytest.mark.parametrize("duration", [0.5, 0.0, -3.0, float("nan")])
def test_too_short_a_mission_is_refused(duration):
    with pytest.raises(ValueError, match="--duration"):
        generate(4, 4, duration_s=duration)
