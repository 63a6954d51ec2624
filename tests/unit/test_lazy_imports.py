"""What a command does not use, it does not import (issue 11: imports cost every command).

Each check runs in a fresh interpreter, since this test process has imported everything already.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sitl_bridge.fleet.metrics import hull_distance
from tests.conftest import REPO


def _imported_after(code: str) -> set[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, check=True
    )
    return set(json.loads(out.stdout.splitlines()[-1]))


def test_the_fleet_parser_imports_no_plotting_no_sitl_processes_no_scipy_optimize_no_mqtt():
    mods = _imported_after("from sitl_bridge.fleet.cli import _parser\n_parser()")
    for heavy in ("matplotlib", "scipy.optimize", "sitl_bridge.fleet.sitl.processes", "aiomqtt"):
        assert heavy not in mods, heavy


def test_the_sim_and_run_writer_modules_import_neither_matplotlib_nor_scipy_optimize():
    mods = _imported_after("import sitl_bridge.fleet.rundir, sitl_bridge.fleet.sim")
    assert "matplotlib" not in mods
    assert "scipy.optimize" not in mods


def test_the_sitl_package_still_hands_out_its_names():
    from sitl_bridge.fleet import sitl
    from sitl_bridge.fleet.sitl.run import SitlRun
    from sitl_bridge.fleet.sitl.start import ports_in_use

    assert sitl.SitlRun is SitlRun and sitl.ports_in_use is ports_in_use
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = sitl.no_such_name


def test_hull_distance_of_points_inside_on_and_outside_a_square():
    square = np.array([[1.0, 0, 1], [-1, 0, 1], [0, 1, 1], [0, -1, 1]])
    points = np.array([[0.1, 0.1, 1.0], [0.5, 0.5, 1.0], [0.0, 0.0, 1.5], [2.0, 0.0, 1.0]])
    np.testing.assert_allclose(hull_distance(points, square), [0.0, 0.0, 0.5, 1.0], atol=1e-5)
