"""``fleet sitl --netns``: the fleet's companions in network namespaces over an impaired mesh.

Real namespaces, veths, nftables and processes (needs root, as CI runs). A lockstep fleet of
two leaders and one follower flies a 12 s mission with 10 % mesh loss: it must finish (exit 0),
the follower inside the leaders' hull, the loss measured where it was applied, and nothing left
afterwards (namespaces, root links, processes, ports). A second flight is interrupted with
SIGINT mid-mission and must leave nothing either.

Ports: only 30000-34999 (other suites fly fleets on this machine at the same time): MAVLink
30000+k, the bridge's endpoints 30200+k, the mesh 30400+k; the interrupted flight +500.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.config import load_fleet_config
from sitl_bridge.fleet.sitl import ports_in_use
from sitl_bridge.impairment import find
from sitl_bridge.impairment.processes import running
from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet
from tests.fixtures.netns import assert_no_leftovers, netns_clean  # noqa: F401

pytestmark = pytest.mark.timeout(600)
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root")
PORTS = (30000, 34999)


def fleet_file(path: Path, base: int, duration_s: float = 12.0) -> Path:
    assert PORTS[0] <= base and base + 402 <= PORTS[1]
    data = minimal_fleet()
    data["fleet"]["name"] = "netnstest"
    data["fleet"]["safety_distance_m"] = 0.2
    data["controller"]["rate_hz"] = 50.0
    data["mission"]["duration_s"] = duration_s
    for k, v in enumerate(data["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
    data["vehicles"][2]["initial"] = [0.3, -0.8, 0.0, 0.0]
    data["mesh"] = {"base_port": base + 400}
    # a loaded shared box can stall a companion for seconds: don't detach it for that
    data["sitl"] = {"bind_base_port": base + 200, "gcs": False, "lockstep_timeout_s": 10.0}
    data["sim"] = {"settle_s": 6.0}
    path.write_text(dumps(data, header=f"test_fleet_sitl_netns, ports {base}..{base + 402}"))
    return path


def fleet(*args: str | Path, **kw) -> subprocess.Popen:
    argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", *map(str, args)]
    return subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


def assert_all_gone(out: Path, config_path: Path) -> None:
    """No namespace, root link, process or port of the run is left."""
    metrics = (
        json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    )
    processes = json.loads((out / "processes.json").read_text())
    derived = (out / "fleet.netns.toml").read_text()
    run_id = derived.split("namespaces of run ", 1)[1].split(",", 1)[0]
    assert_no_leftovers(run_id)
    assert not find(run_id)
    pids = [c["pid"] for c in processes["companions"].values() if c["pid"]]
    pids.append(processes["bridge"]["pid"])
    assert pids and not [p for p in pids if p and running(p)]
    source = load_fleet_config(config_path)
    assert ports_in_use(source) == []
    if metrics:
        assert metrics["impairment"]["leftovers"] is False


def companion_logs(out: Path) -> str:
    return "".join(
        f"\n--- {log.name}\n" + log.read_text()[-1500:] for log in sorted(out.glob("logs/*.log"))
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--loss", "10"], "--loss needs --netns"),
        (["--netns", "--loss", "120"], "--loss must be 0-100 %, got 120"),
        (["--netns", "--rate", "2"], "--rate must be 8-10000000 kbit/s, got 2"),
        (["--netns", "--delay", "-1"], "--delay must be 0-10000 ms, got -1"),
        (["--netns", "--jitter", "5"], "--jitter must be 0 to --delay (0 ms), got 5"),
    ],
)
def test_impairment_values_are_checked_in_one_line(tmp_path, args, message):
    path = fleet_file(tmp_path / "fleet.toml", 30000)
    proc = fleet(path, "--out", tmp_path / "run", *args)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert err.strip() == f"fleet: error: {message}"
    assert not (tmp_path / "run" / "fleet.netns.toml").exists()


@needs_root
@pytest.mark.usefixtures("netns_clean")
def test_lockstep_fleet_flies_through_ten_percent_mesh_loss(tmp_path):
    path = fleet_file(tmp_path / "fleet.toml", 30000)
    out = tmp_path / "run"
    args = ("--lockstep", "--netns", "--loss", "10", "--no-sim", "--timeout", "480")
    proc = fleet(path, "--out", out, *args)
    stdout, stderr = proc.communicate(timeout=540)
    assert proc.returncode == 0, stdout + stderr[-3000:] + companion_logs(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["failures"] == []
    assert m["collisions"] == 0
    assert m["hull_inside_fraction"] >= 0.99  # the follower sits between its leaders
    assert m["containment_error_rms_m"] < 0.05
    assert m["sim_time_s"] >= 11.0

    imp = m["impairment"]
    assert imp["netns"] and imp["loss_pct"] == 10.0 and imp["kbit"] is None
    link = imp["link"]
    arrived = link["nft_dropped"] + link["nft_passed"]
    assert arrived > 3000  # 3 vehicles x 2 copies x 50 Hz over the flight
    sigma = 100.0 * (0.1 * 0.9 / arrived) ** 0.5
    assert abs(link["nft_loss_pct"] - 10.0) < 5 * sigma, link
    assert link["tbf_dropped"] == 0 and link["udp_rcvbuf_errors"] == 0
    mesh = imp["mesh"]
    assert abs(mesh["gap_loss_pct"] - link["nft_loss_pct"]) < 2.0, mesh  # the mesh sees it too
    assert mesh["latency_p50_ms"] is not None and mesh["age_mean_s"] < 0.1
    for vid in ("L1", "L2", "F1"):
        assert mesh["per_vehicle"][vid]["accepted"] > 0

    # the mesh went over the namespaces' addresses, MAVLink over the point-to-point links
    derived = load_fleet_config(out / "fleet.netns.toml")
    for v in derived.vehicles:
        assert v.mesh_address[0].startswith("198.18.0.")
        assert v.mavlink_url.startswith("udpin:198.19.")
    assert "## Impairment (network namespaces)" in (out / "report.md").read_text()
    assert_all_gone(out, path)


@needs_root
@pytest.mark.usefixtures("netns_clean")
def test_interrupted_flight_leaves_no_namespace(tmp_path):
    path = fleet_file(tmp_path / "fleet.toml", 30500, duration_s=60.0)
    out = tmp_path / "run"
    proc = fleet(path, "--out", out, "--netns", "--loss", "30", "--no-sim")
    deadline = time.monotonic() + 300
    while not (out / "processes.json").exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.2)
    time.sleep(2.0)  # companions up and flying
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-3000:]
    assert "fleet: interrupted" in stderr
    assert_all_gone(out, path)
