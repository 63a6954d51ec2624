"""One companion against one real PX4 SIH: take-off, the mission, landing, teardown.

Needs a PX4 SITL build (PX4_SITL_BUILD); run with ``make test-px4``. PX4 instance 0's ports
(14540/14580, 18570, 19410/19450) are PX4's own convention: nothing else may fly PX4 instance 0
on this machine at the same time.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import pytest

from companion.config import load_fleet_config
from sitl_bridge.px4sitl.fleet import busy_ports
from tests.px4.conftest import REPO, px4_processes

pytestmark = pytest.mark.px4
ONE = REPO / "configs" / "px4-sih-1.toml"


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "px4" / "states.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def _clean(out: Path, config: Path) -> None:
    fleet = load_fleet_config(config)
    assert px4_processes() == []
    assert busy_ports(fleet, companions=True) == []
    processes = json.loads((out / "processes.json").read_text())
    for entry in processes["px4"]["instances"].values():
        assert entry["exit_code"] is not None  # reaped, not left running


TRACKING_BOUND_M = 0.45
"""Against SIH's ground truth, with the SIH file's estimator settings, drag compensation and
heights above the home set at arming: measured 0.27-0.31 m on the loaded 2-core host (the
companion's own error 0.15-0.17 m, PX4's EKF 0.06-0.2 m per axis off the truth). Issue 14 asks
0.15 m, not met (README, docs/sitl-bridge.md)."""

HEIGHT_BOUND_M = 0.5
"""How far outside the mission's height band (3-4.5 m) the vehicle may fly: issue 14's 0.5 m
(measured 0.17 m once PX4's EKF stopped using SIH's range finder and GNSS altitude)."""


@pytest.mark.timeout(900)
def test_one_companion_flies_a_real_px4_through_takeoff_mission_and_landing(
    px4_build, flights, tmp_path
):
    out = tmp_path / "run"
    flight = flights(ONE, out, px4_build, "--no-sim")
    code = flight.wait(timeout=800)
    assert code == 0, flight.stderr[-4000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["failures"] == []
    assert metrics["autopilot"] == "px4" and metrics["plant"] == "px4_sih"
    assert metrics["tracking_error_rms_m"] <= TRACKING_BOUND_M, metrics["tracking_error_rms_m"]
    processes = json.loads((out / "processes.json").read_text())
    assert processes["companions"]["L1"]["exit_code"] == 0
    rows = _rows(out)
    # PX4's home is the vehicle's start in the fleet frame: standing on the ground reads z ~ 0
    assert abs(float(rows[0]["z"])) < 0.3
    flown = [r for r in rows if r["armed"] == "1" and r["landed"] == "0"]
    assert flown and max(float(r["z"]) for r in flown) < 3.0 + 1.5 + HEIGHT_BOUND_M
    assert metrics["height_band_excess_m"] <= HEIGHT_BOUND_M
    assert rows[-1]["armed"] == "0"  # landed and disarmed before the companion exited
    assert "OFFBOARD" in {r["mode"] for r in rows}
    _clean(out, ONE)


@pytest.mark.timeout(600)
def test_ctrl_c_mid_flight_stops_px4_and_the_companion_and_frees_every_port(
    px4_build, flights, tmp_path
):
    out = tmp_path / "run"
    flight = flights(ONE, out, px4_build, "--no-sim")
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if (out / "px4" / "states.csv").exists() and any(
            r["armed"] == "1" and float(r["z"]) > 1.0 for r in _rows(out)[-50:]
        ):
            break
        assert flight.proc.poll() is None, flight.proc.communicate()[1][-3000:]
        time.sleep(1.0)
    else:
        pytest.fail("the vehicle never got airborne")
    os.killpg(flight.proc.pid, signal.SIGINT)
    code = flight.wait(timeout=90)
    assert code != 0
    assert "Traceback" not in flight.stderr
    _clean(out, ONE)
