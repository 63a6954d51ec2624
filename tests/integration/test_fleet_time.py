"""Fleets whose autopilots share no clock, no datum and no hurry (issue 14, items 2-5).

Real processes through ``fleet sitl``: one ``sitl-bridge`` whose emulated PX4s boot seconds
apart (``[sitl] boot_offsets_s``), sit on homes 1.4 m above and 0.7 m below the fleet origin's
datum (``home_alt_offsets_m``) and, in the slow flight, decide modes and arming 3 s late, lose
their first parameter echoes and refuse LAND twice; one ``companion`` per vehicle, started with
``[link] start = "fleet"``. Judged from what the run leaves: the bridge's ground truth, each
companion's flight log, mesh statistics and log, processes.json.

Ports come from test_fleet_sitl's ``port_block`` (20000-24999, file-locked blocks of 100).
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.toml_write import dumps
from tests.conftest import minimal_fleet, run_fleet
from tests.integration.test_fleet_sitl import port_block  # noqa: F401 (fixture)

pytestmark = pytest.mark.timeout(900)

IDS = ("L1", "L2", "F1")
BOOT_S = {"L1": 0.0, "L2": 2.5, "F1": 5.0}
LIFT_M = {"L2": 1.4, "F1": -0.7}
TAKEOFF_M = 1.0
WIND_START_S = 2.0
"""Mission time the (steady, gentle) wind starts: the bridge must count it from the agreed start."""


def fleet_file(path: Path, base: int, sitl: dict | None = None, link: dict | None = None) -> Path:
    d = minimal_fleet()
    d["fleet"]["name"] = "fleettime"
    for k, v in enumerate(d["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
    d["mesh"] = {"base_port": base + 40}
    d["sitl"] = {
        "bind_base_port": base + 20,
        "gcs": False,
        "params": {"COM_DISARM_LAND": 0.5},
        "boot_offsets_s": BOOT_S,
        "home_alt_offsets_m": LIFT_M,
        **(sitl or {}),
    }
    d["link"] = {"start": "fleet", **(link or {})}
    d["wind"] = {
        "model": "von_karman",
        "start_s": WIND_START_S,
        "mean_speed_m_s": 1.0,
        "sigma_m_s": [0.0, 0.0, 0.0],
    }
    d["controller"]["rate_hz"] = 50.0
    d["mission"]["duration_s"] = 8.0
    path.write_text(dumps(d, header=f"test_fleet_time, ports {base}..{base + 99}"))
    return path


def flight_rows(run: Path, vid: str) -> list[dict]:
    logs = [p for p in (run / "logs" / vid).glob(f"{vid}-*.csv") if ".events" not in p.name]
    assert len(logs) == 1, logs
    with logs[0].open() as fh:
        return list(csv.DictReader(fh))


def truth(run: Path) -> dict[str, dict[float, float]]:
    out: dict[str, dict[float, float]] = {v: {} for v in IDS}
    with (run / "bridge" / "states.csv").open() as fh:
        for row in csv.DictReader(fh):
            out[row["vehicle"]][round(float(row["t"]), 3)] = float(row["z"])
    return out


def check_flight(run: Path, lockstep: bool) -> dict:
    """Every assertion both clocks share; returns per-vehicle figures for the report."""
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["failures"] == [], metrics["failures"]
    agreed = set()
    z_truth = truth(run)
    figures = {}
    for vid in IDS:
        text = (run / "logs" / f"{vid}.log").read_text()
        agreed |= set(re.findall(r"mission time 0 at fleet time ([0-9.]+)", text))
        assert "after mission time 0" not in text, text
        mesh = json.loads(next((run / "logs" / vid).glob("*.mesh.json")).read_text())
        accepted = mesh["accepted"] / mesh["datagrams"]
        assert accepted >= 0.99, (vid, mesh)
        assert "future" not in mesh["dropped"] and "stale" not in mesh["dropped"], mesh
        offsets = [p["clock_offset_ms"] for p in mesh["peers"]]
        # one host, one wall clock: the offset estimate is the loopback delay floor
        assert all(o is not None and abs(o) < 50.0 for o in offsets), offsets
        assert not any(p["clock_outside_window"] for p in mesh["peers"])
        assert "clock offsets ms:" in text
        rows = flight_rows(run, vid)
        flying = [r for r in rows if r["mode"] == "flying"]
        assert flying, vid
        t0 = float(flying[0]["t"])
        # take-off runs: the vehicle flies from mission time 0 on, standing on its home
        assert t0 < 0.1, (vid, t0)
        assert abs(float(flying[0]["z"])) < 0.02, (vid, flying[0]["z"])
        ground = [float(r["z"]) for r in rows if r["mode"] in ("preflight", "waiting_start")]
        assert ground and max(abs(z) for z in ground) < 0.02, (vid, min(ground), max(ground))
        assert max(z_truth[vid].values()) > 0.9 * TAKEOFF_M
        if lockstep:  # the same instant in both logs: the companion's height is the truth's
            boot = np.array([float(r["state_boot_ms"]) for r in flying])
            bridge_t = np.round((boot - 1000 * BOOT_S[vid]) / 1000.0, 3)
            pairs = [
                (float(r["z"]), z_truth[vid][b])
                for r, b in zip(flying, bridge_t, strict=True)
                if b in z_truth[vid]
            ]
            assert len(pairs) > 100
            err = max(abs(a - b) for a, b in pairs)
            assert err < 0.01, (vid, err)
        figures[vid] = {"accepted": accepted, "offsets_ms": offsets, "t0": t0}
    assert len(agreed) == 1, agreed  # every companion computed the same start
    figures["wind_from_s"] = check_wind_on_mission_time(run)
    return figures


def check_wind_on_mission_time(run: Path) -> float:
    """The bridge started the wind at ``WIND_START_S`` of mission time, as ``fleet sim`` does,
    not of its own clock (the agreed start is seconds after the bridge's time 0)."""
    vid = IDS[0]
    first = next(r for r in flight_rows(run, vid) if r["mode"] == "flying")
    zero = float(first["state_boot_ms"]) / 1000.0 - BOOT_S[vid] - float(first["t"])
    assert zero > WIND_START_S  # otherwise bridge time would pass the test too
    with (run / "bridge" / "states.csv").open() as fh:
        windy = next(
            float(r["t"]) for r in csv.DictReader(fh) if float(r["wind_x"]) or float(r["wind_y"])
        )
    mission_s = windy - zero
    assert WIND_START_S - 0.02 <= mission_s <= WIND_START_S + 0.1, (windy, zero)
    return mission_s


@pytest.mark.parametrize("slow", [False, True], ids=["offsets", "offsets+slow-commander"])
def test_lockstep_fleet_with_boot_and_datum_offsets(tmp_path, port_block, slow):  # noqa: F811
    sitl = {"commander_delay_s": 3.0, "missed_param_echoes": 2, "refused_lands": 2} if slow else {}
    config = fleet_file(tmp_path / "fleet.toml", port_block(), sitl)
    out = tmp_path / "run"
    proc = run_fleet("sitl", config, "--lockstep", "--no-sim", "--out", out, timeout=850)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    figures = check_flight(out, lockstep=True)
    print(figures)
    logs = {vid: (out / "logs" / f"{vid}.log").read_text() for vid in IDS}
    processes = json.loads((out / "processes.json").read_text())
    assert all(c["exit_code"] == 0 for c in processes["companions"].values()), processes
    if slow:
        for vid, text in logs.items():
            # PX4 refused LAND twice: the companion asked until the HEARTBEAT showed it
            took = re.search(r"autopilot took LAND after (\d+) requests", text)
            assert took and int(took.group(1)) >= 3, (vid, text[-2000:])
            assert "done (landed and disarmed)" in text
        stats = json.loads((out / "bridge" / "bridge_stats.json").read_text())["vehicles"]
        for vid in IDS:
            counters = stats[vid]["counters"] if "counters" in stats[vid] else stats[vid]
            assert counters["land_refused"] == 2 and counters["param_echo_missed"] == 2
            assert counters["command_delayed"] >= 3  # OFFBOARD, arm, LAND (and the re-asks)


@pytest.mark.timeout(300)
def test_realtime_fleet_with_boot_and_datum_offsets(tmp_path, port_block):  # noqa: F811
    config = fleet_file(tmp_path / "fleet.toml", port_block())
    out = tmp_path / "run"
    proc = run_fleet("sitl", config, "--realtime", "--no-sim", "--out", out, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    print(check_flight(out, lockstep=False))


def test_a_datum_mismatch_beyond_tolerance_refuses_to_fly(tmp_path, port_block):  # noqa: F811
    """L1's home 25 m above the fleet origin's datum (tolerance 10 m): L1 says so in one line
    and exits 5 without arming; the others never hear it ready and give up naming it."""
    config = fleet_file(
        tmp_path / "fleet.toml",
        port_block(),
        {"home_alt_offsets_m": {"L1": 25.0}},
        {"fleet_ready_timeout_s": 5.0},
    )
    out = tmp_path / "run"
    proc = run_fleet("sitl", config, "--lockstep", "--no-sim", "--out", out, timeout=600)
    assert proc.returncode != 0
    processes = json.loads((out / "processes.json").read_text())
    codes = {vid: c["exit_code"] for vid, c in processes["companions"].items()}
    assert codes == {"L1": 5, "L2": 1, "F1": 1}, codes
    l1 = (out / "logs" / "L1.log").read_text()
    errors = [line for line in l1.splitlines() if " ERROR " in line]
    assert len(errors) == 1 and "25.00 m up/down" in errors[0], errors
    assert "not heard from L1" in (out / "logs" / "L2.log").read_text()
    with (out / "bridge" / "states.csv").open() as fh:
        assert not any(row["armed"] == "1" for row in csv.DictReader(fh))
