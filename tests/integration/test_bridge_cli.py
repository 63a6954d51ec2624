"""The ``sitl-bridge`` command: one-line refusals, clean shutdown, files that survive a kill."""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from sitl_bridge.bridge.harness import BridgeProcess
from tests.conftest import REPO
from tests.fixtures.mavclient import MavClient
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import free_ports, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges


def _cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "sitl_bridge.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_line_refusal(result, needle):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith("sitl-bridge: ") and needle in lines[0], lines[0]


def test_bad_arguments_and_configs_are_one_line(tmp_path):
    fleet = write_fleet(tmp_path)
    cfg = str(fleet.path)
    _one_line_refusal(_cli("--config", str(tmp_path / "missing.toml")), "cannot read")
    _one_line_refusal(_cli("--config", cfg, "--vehicles", "L9"), "L9")
    _one_line_refusal(_cli("--config", cfg, "--lockstep", "--realtime"), "not allowed")
    _one_line_refusal(_cli("--config", cfg, "--duration", "-1"), "--duration")
    _one_line_refusal(_cli("--config", cfg, "--frobnicate"), "unrecognized")
    _one_line_refusal(_cli(), "--config")
    bad = write_fleet(tmp_path, sitl={"lockstep_timeout_s": -1.0}, name="bad.toml")
    _one_line_refusal(_cli("--config", str(bad.path)), "sitl.lockstep_timeout_s")
    odd = write_fleet(tmp_path, rate_hz=300.0, name="odd.toml")  # 3.33 ms steps
    _one_line_refusal(_cli("--config", str(odd.path), "--lockstep"), "controller.rate_hz")


def test_colliding_ports_are_refused_naming_the_vehicles(tmp_path):
    lines = ["[fleet]", 'name = "big"', "safety_distance_m = 0.2", "[mission]", "duration_s = 9.0"]
    lines += ["[[mission.formations]]", 'name = "f"', "start_s = 0.0"]
    ids = [f"V{k}" for k in range(64)]
    lines.append("offsets = { " + ", ".join(f"{i} = [0.0, 0.0, 0.0]" for i in ids) + " }")
    for k, vid in enumerate(ids):
        lines += ["[[vehicles]]", f'id = "{vid}"', 'role = "leader"']
        lines.append(f"initial = [{k}.0, 0.0, 0.0]")
    path = tmp_path / "big.toml"
    path.write_text("\n".join(lines) + "\n")
    _one_line_refusal(_cli("--config", str(path)), "V40")


def test_a_busy_port_is_one_line_exit_1(tmp_path):
    fleet = write_fleet(tmp_path)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", fleet.bridge_ports[0]))
        result = _cli("--config", str(fleet.path), "--duration", "1")
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert "cannot bind" in last and str(fleet.bridge_ports[0]) in last
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_files_written_and_ports_freed(tmp_path, bridges, sig):
    fleet = write_fleet(tmp_path, n=2)
    out = tmp_path / "run"
    proc = bridges(fleet, "--realtime", "--out", str(out))
    time.sleep(2.0)
    proc.proc.send_signal(sig)
    assert proc.proc.wait(20) == 0
    rows = list(csv.DictReader((out / "states.csv").open()))
    assert {r["vehicle"] for r in rows} == {"L1", "L2"}
    assert float(rows[-1]["t"]) > 1.5
    assert list(rows[0])[:9] == ["t", "vehicle", "x", "y", "z", "yaw", "vx", "vy", "vz"]
    stats = json.loads((out / "bridge_stats.json").read_text())
    assert set(stats["vehicles"]) == {"L1", "L2"} and stats["sim_time_s"] > 1.5
    assert "stopped at" in proc.stderr()
    for port in fleet.bridge_ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))


def test_sigkill_loses_at_most_about_a_second(tmp_path):
    fleet = write_fleet(tmp_path)
    out = tmp_path / "run"
    proc = BridgeProcess(["--config", str(fleet.path), "--realtime", "--out", str(out)], REPO)
    client = fleet.client()
    try:
        proc.start(180)
        time.sleep(3.0)
        lpn = client.fresh("LOCAL_POSITION_NED")  # the bridge's own clock, just before the kill
        proc.proc.kill()
        proc.proc.wait(10)
    finally:
        proc.close()
        client.close()
    rows = list(csv.DictReader((out / "states.csv").open()))
    now = lpn.time_boot_ms / 1000.0
    assert now > 2.0 and float(rows[-1]["t"]) >= now - 1.0, (rows[-1]["t"], now)


def test_serving_a_subset_keeps_instance_numbers(tmp_path, bridges):
    fleet = write_fleet(tmp_path, n=3)
    proc = bridges(fleet, "--realtime", "--vehicles", "L2")
    assert any("vehicle L2 sysid 2" in line for line in proc.stdout_lines)
    client = fleet.client(1)
    assert client.heartbeat_state(2, 10.0) is not None
    for k in (0, 2):  # the others' ports are not bound
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", fleet.bridge_ports[k]))


def test_gcs_link_streams_at_the_ground_station_rates(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    gcs_bind, gcs_peer = free_ports(2)
    with fleet.path.open("a") as fh:  # the file ends with [sitl.endpoints.L1]
        fh.write(f'gcs_bind = "127.0.0.1:{gcs_bind}"\ngcs_peer = "127.0.0.1:{gcs_peer}"\n')
    gcs = MavClient(("127.0.0.1", gcs_bind), gcs_peer)
    proc = bridges(fleet, "--realtime", "--gcs")
    assert any(f"gcs 127.0.0.1:{gcs_bind}" in line for line in proc.stdout_lines)
    assert gcs.heartbeat_state(1, 10.0) is not None
    kinds = [m.get_type() for m in gcs.drain(2.0)]
    assert kinds.count("LOCAL_POSITION_NED") >= 60  # 50 Hz on the GCS link in SITL
    assert kinds.count("SYS_STATUS") <= 4  # 1 Hz there
    assert fleet.client().heartbeat_state(1, 5.0) is not None  # the API link is still up
