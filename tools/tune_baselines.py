"""Grid-search the PID and ASMC baselines' gains on a fleet file, once, by IAE.

The comparison is only fair if the baselines are tuned as seriously as the paper's law is
configured. This runs each candidate on the full scenario (same plant, wind and seed as
``fleet compare``) and prints the gains with the lowest IAE per baseline (the comparison's
metric; separation is reported, not optimised); the chosen values then live in the fleet
file's ``[controller.pid]`` / ``[controller.asmc]`` tables.

    .venv/bin/python tools/tune_baselines.py configs/paper.toml
"""

from __future__ import annotations

import dataclasses
import itertools
import sys

from companion.config import ControllerKind, load_fleet_config
from companion.config.schema import AsmcGains, PidGains
from sitl_bridge.config import load_simulation_config
from sitl_bridge.fleet.rundir import score
from sitl_bridge.fleet.sim import RunOptions, simulate


def _run(config, sim, kind, **gains):
    section = config.controller
    if kind is ControllerKind.PID:
        section = dataclasses.replace(section, pid=PidGains(**gains))
    else:
        section = dataclasses.replace(section, asmc=AsmcGains(**gains))
    cfg = dataclasses.replace(config, controller=section)
    run = simulate(cfg, sim, RunOptions(controller=kind))
    m = score(run.record, cfg, sim.sim.settle_s, sim.sim.airborne_altitude_m)
    return m["iae"], m["control_effort"], m["collisions"]


def main(path: str) -> None:
    config = load_fleet_config(path)
    sim = load_simulation_config(config)
    grids = {
        ControllerKind.PID: [
            {"kp": kp, "ki": ki, "kd": kd}
            for kp, ki, kd in itertools.product([1.0, 2.0, 4.0, 8.0], [0.0, 1.0, 4.0], [0.0, 0.1])
        ],
        ControllerKind.ASMC: [
            {"adaptation_rate": a, "epsilon": e, "boundary_layer": b, "k_min": 0.1, "k0": 0.5}
            for a, e, b in itertools.product(
                [0.25, 1.0, 4.0, 16.0], [0.02, 0.05, 0.2], [0.5, 1.0, 2.0]
            )
        ],
    }
    for kind, grid in grids.items():
        results = []
        for gains in grid:
            iae, effort, collisions = _run(config, sim, kind, **gains)
            results.append((collisions > 0, iae, effort, gains))
            print(
                f"{kind.value:>5} {gains} iae {iae:.3f} effort {effort:.1f} "
                f"collisions {collisions}",
                flush=True,
            )
        best = min(results, key=lambda r: r[1])
        print(
            f"best {kind.value}: {best[3]} (iae {best[1]:.3f}, effort {best[2]:.1f}, "
            f"{'with' if best[0] else 'no'} pair-events)"
        )
        safe = [r for r in results if not r[0]]
        if safe:
            s = min(safe, key=lambda r: r[1])
            print(f"best {kind.value} without pair-events: {s[3]} (iae {s[1]:.3f})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "configs/paper.toml")
