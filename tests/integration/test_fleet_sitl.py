"""``fleet sitl`` end to end: one ``sitl-bridge`` and one ``companion`` per drone, real processes.

Real OS processes on real UDP ports, no mocks: the command line is run as a user runs it and
judged from what it leaves behind (the bridge's ground truth, metrics.json, processes.json,
report.md, its exit status) and from the machine afterwards (no process of the run alive, none
of its ports bound).

Ports: only 20000-24999 (other suites fly fleets on this machine at the same time). Each test
takes a block of 100 ports under a file lock (``port_block``): MAVLink base+k, the bridge's
endpoints base+20+k, the mesh base+40+k; GCS links off. Missions are short (10 s, lockstep) so
the file stays well under two minutes on a loaded two-core box.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_fleet_config
from companion.control.safety.barrier import silent_reach
from companion.safety_settings import parse_safety_section
from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet

pytestmark = pytest.mark.timeout(400)

PORT_RANGE = (20000, 24999)
BLOCK = 100
MISSION_S = 10.0
# [link] start_at_s, the bridge time of mission time 0: the companions arm arm_lead_s = 3 s
# ahead, after the emulated PX4's first second of boot (UNINIT)
START_AT_S = 4.5
SAFETY_M = 0.3


# -- ports -----------------------------------------------------------------------------------


def _block_free(base: int) -> bool:
    for port in range(base, base + BLOCK):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


@pytest.fixture(scope="module")
def port_block() -> Iterator:
    """``take()`` → the base of 100 UDP ports in 20000-24999 that no other test (of any run of
    this file) holds and nothing binds right now; held until the module ends."""
    held = []

    def take() -> int:
        for base in range(PORT_RANGE[0], PORT_RANGE[1] + 1 - BLOCK + 1, BLOCK):
            lock = open(f"/tmp/quadfleet-fleet-sitl-ports-{base}.lock", "w")  # noqa: SIM115
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                lock.close()
                continue
            if _block_free(base):
                held.append(lock)
                return base
            lock.close()
        raise RuntimeError(f"no free block of {BLOCK} UDP ports in {PORT_RANGE}")

    yield take
    for lock in held:
        lock.close()


# -- fleet files -----------------------------------------------------------------------------


def _place(data: dict, base: int, params: dict | None = None) -> dict:
    """Ports from the block, the clock and the short mission every test here flies."""
    assert PORT_RANGE[0] <= base and base + BLOCK - 1 <= PORT_RANGE[1]
    for k, v in enumerate(data["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
    data["mesh"] = {**data.get("mesh", {}), "base_port": base + 40}
    data["sitl"] = {
        **data.get("sitl", {}),
        "bind_base_port": base + 20,
        "gcs": False,
        # PX4 disarms 2 s after landing by default; half a second shortens every run's tail
        "params": {"COM_DISARM_LAND": 0.5, **(params or {})},
    }
    data["link"] = {**data.get("link", {}), "start_at_s": START_AT_S}
    data["controller"]["rate_hz"] = 50.0
    data["mission"]["duration_s"] = MISSION_S
    data["fleet"]["safety_distance_m"] = SAFETY_M
    return data


def three_vehicles(path: Path, base: int, mission_s: float = MISSION_S) -> Path:
    """conftest's minimal fleet: L1 (1, 0), L2 (-1, 0), F1 from (0, -1) to their midpoint."""
    data = _place(minimal_fleet(), base)
    data["mission"]["duration_s"] = mission_s
    data["fleet"]["name"] = "sitl3"
    path.write_text(dumps(data, header=f"test_fleet_sitl, ports {base}..{base + BLOCK - 1}"))
    return path


def four_vehicles(path: Path, base: int) -> Path:
    """L1 (2.4, 0), L2 (-2.4, 0); F2 between them (midpoint), F1 between L1 and F2.

    F1's containment point is (L1 + F2) / 2 = (0.75 L1 + 0.25 L2) = (1.2, 0): no law depends on
    F1, so killing it takes nothing from the others' containment problem, only a neighbour.
    """
    data = minimal_fleet()
    data["fleet"]["name"] = "sitl4"
    data["mission"]["formations"][0]["offsets"] = {"L1": [2.4, 0.0, 0.0], "L2": [-2.4, 0.0, 0.0]}
    data["vehicles"] = [
        {"id": "L1", "role": "leader", "initial": [2.4, 0.0, 0.0, 0.0]},
        {"id": "L2", "role": "leader", "initial": [-2.4, 0.0, 0.0, 0.0]},
        {
            "id": "F1",
            "role": "follower",
            "neighbours": ["L1", "F2"],
            "initial": [1.2, -1.0, 0.0, 0.0],
        },
        {
            "id": "F2",
            "role": "follower",
            "neighbours": ["L1", "L2"],
            "initial": [0.0, -1.0, 0.0, 0.0],
        },
    ]
    data["link"] = {
        "offboard_loss_action": "hold",  # COM_OBL_RC_ACT = 5: the killed drone hovers in place
        "offboard_loss_timeout_s": 0.3,  # COM_OF_LOSS_T: the failsafe engages 0.3 s after
    }
    # The filter on, the killed drone an obstacle once silent for 0.1 s (5 mesh ticks; in
    # lockstep a live neighbour's packet is never late): a ball around where it was last heard,
    # sized from its heard speed and command, COM_OF_LOSS_T and Hold's braking
    # (barrier.silent_reach). The test checks from the ground truth that the real drone stays
    # inside it.
    data["safety"] = {"filter": "cbf", "silent_after_s": 0.1}
    data = _place(data, base)
    path.write_text(dumps(data, header=f"test_fleet_sitl, ports {base}..{base + BLOCK - 1}"))
    return path


# -- running the harness ---------------------------------------------------------------------


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its parent to reap it counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def processes_of(out: Path) -> list[int]:
    """Live processes whose command line names the run directory (bridge and companions)."""
    mine = str(out)
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            pid = int(entry.name)
            if mine in _cmdline(pid) and _alive(pid):
                found.append(pid)
    return found


class Harness:
    """``python -m sitl_bridge.fleet.cli sitl CONFIG --out OUT ARGS...`` as a child process."""

    def __init__(self, config: Path, out: Path, *args: str) -> None:
        self.out = out
        self.argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config)]
        self.argv += ["--out", str(out), "--lockstep", "--no-sim", *args]
        self.proc = subprocess.Popen(
            self.argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.stdout = self.stderr = ""

    def wait(self, timeout: float) -> int:
        self.stdout, self.stderr = self.proc.communicate(timeout=timeout)
        return self.proc.returncode

    def cleanup(self) -> None:
        """Whatever happened: the harness and every process of its run are gone after this."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
        for pid in processes_of(self.out):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def harnesses() -> Iterator:
    """``start(config, out, *args)`` → a running Harness; all are cleaned up afterwards."""
    started: list[Harness] = []

    def start(config: Path, out: Path, *args: str) -> Harness:
        h = Harness(config, out, *args)
        started.append(h)
        return h

    yield start
    for h in started:
        h.cleanup()


def fly(start, config: Path, out: Path, *args: str, timeout: float = 300.0) -> Harness:
    h = start(config, out, *args)
    h.wait(timeout)
    return h


# -- reading a run ---------------------------------------------------------------------------


def ground_truth(out: Path) -> dict[float, dict[str, dict[str, str]]]:
    """The bridge's states.csv: bridge time -> vehicle -> row."""
    rows: dict[float, dict[str, dict[str, str]]] = {}
    with (out / "bridge" / "states.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            rows.setdefault(float(row["t"]), {})[row["vehicle"]] = row
    return rows


def pos(row: dict[str, str]) -> tuple[float, float, float]:
    return float(row["x"]), float(row["y"]), float(row["z"])


def dist(a, b) -> float:
    return math.dist(a, b)


def mid(a, b, w: float = 0.5):
    return tuple(w * x + (1.0 - w) * y for x, y in zip(a, b, strict=True))


def segment_distance(p, a, b) -> tuple[float, float]:
    """(distance from p to segment ab, position of p's projection along it, 0 at a, 1 at b)."""
    ab = [y - x for x, y in zip(a, b, strict=True)]
    ap = [y - x for x, y in zip(a, p, strict=True)]
    s = sum(u * v for u, v in zip(ab, ap, strict=True)) / sum(u * u for u in ab)
    foot = [x + min(max(s, 0.0), 1.0) * u for x, u in zip(a, ab, strict=True)]
    return dist(p, foot), s


def min_separation(truth, ids, since: float = -math.inf) -> tuple[float, tuple[str, str], float]:
    best = (math.inf, ("", ""), math.nan)
    for t, rows in truth.items():
        if t < since or not all(v in rows for v in ids):
            continue
        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                d = dist(pos(rows[a]), pos(rows[b]))
                if d < best[0]:
                    best = (d, (a, b), t)
    return best


def ports_of(processes: dict) -> list[tuple[str, int]]:
    out = []
    for entry in processes["companions"].values():
        for text in entry["ports"].values():
            host, _, port = text.rpartition(":")
            out.append((host, int(port)))
    return out


def bound(ports: list[tuple[str, int]]) -> list[tuple[str, int]]:
    busy = []
    for host, port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                busy.append((host, port))
    return busy


def assert_nothing_left(out: Path, processes: dict) -> None:
    pids = [e["pid"] for e in processes["companions"].values()] + [processes["bridge"]["pid"]]
    assert all(isinstance(p, int) and p > 0 for p in pids), pids
    assert [p for p in pids if _alive(p)] == []
    assert processes_of(out) == []
    ports = ports_of(processes)
    assert len(ports) == 3 * len(processes["companions"])  # bridge, companion, mesh each
    assert bound(ports) == []


# -- a: a small fleet end to end -------------------------------------------------------------


@pytest.fixture(scope="module")
def flown(tmp_path_factory, port_block, harnesses):
    """One lockstep flight of two leaders and a follower (shared by the tests that read it)."""
    root = tmp_path_factory.mktemp("sitl3")
    base = port_block()
    config = three_vehicles(root / "fleet.toml", base)
    started = time.monotonic()
    h = fly(harnesses, config, root / "run")
    return h, config, base, time.monotonic() - started


def test_small_fleet_flies_end_to_end_in_lockstep(flown):
    h, _config, base, _wall = flown
    out = h.out
    assert h.proc.returncode == 0, h.stderr[-3000:]
    assert "Traceback" not in h.stderr
    for name in ("states.csv", "metrics.json", "report.md", "processes.json"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "bridge" / "states.csv").stat().st_size > 0
    assert list(out.glob("*.png")), "no plots"

    processes = json.loads((out / "processes.json").read_text())
    assert set(processes["companions"]) == {"L1", "L2", "F1"}
    for k, vid in enumerate(("L1", "L2", "F1")):
        entry = processes["companions"][vid]
        assert entry["exit_code"] == 0 and entry["killed_at_s"] is None
        assert entry["ports"] == {
            "bridge": f"127.0.0.1:{base + 20 + k}",
            "companion": f"127.0.0.1:{base + k}",
            "mesh": f"127.0.0.1:{base + 40 + k}",
        }
        log = Path(entry["log"])
        assert log.is_file() and "phase landing -> done" in log.read_text()
        assert list(Path(entry["flight_log_dir"]).glob(f"{vid}-*.csv"))
    assert processes["bridge"]["exit_code"] == 0
    assert "ready (lockstep, 3 vehicles" in Path(processes["bridge"]["log"]).read_text()

    # The follower ends at its containment point, inside the leaders' hull (their segment),
    # judged from the bridge's ground truth over the last 2 s of the mission. Measured in
    # lockstep: 1-5 mm. 0.05 m allows ten times that (a tick of mesh delay at the takeoff's
    # speed is 0.02 m) and is still a sixth of the safety distance and 1/40 of the leaders'
    # spacing, so "inside the hull" means something.
    truth = ground_truth(out)
    window = [t for t in truth if MISSION_S - 2.0 <= t - START_AT_S <= MISSION_S]
    assert len(window) >= 90  # 50 Hz ground truth
    worst = 0.0
    for t in window:
        l1, l2, f1 = (pos(truth[t][v]) for v in ("L1", "L2", "F1"))
        off_hull, along = segment_distance(f1, l1, l2)
        assert 0.2 < along < 0.8, (t, along)
        assert off_hull < 0.05, (t, off_hull)
        worst = max(worst, dist(f1, mid(l1, l2)))
        assert truth[t]["F1"]["mode"] == "OFFBOARD"
    assert worst < 0.05, worst
    end = truth[min(window, key=lambda t: abs(t - START_AT_S - MISSION_S))]
    assert abs(pos(end["F1"])[2] - 1.0) < 0.05  # at the takeoff altitude

    m = json.loads((out / "metrics.json").read_text())
    assert m["failures"] == [] and m["collisions"] == 0
    assert m["clock"] == "lockstep" and m["vehicles"] == 3
    assert abs(m["sim_time_s"] - MISSION_S) < 0.1
    own_min, _, _ = min_separation(truth, ("L1", "L2", "F1"), since=START_AT_S + 3.0)
    assert SAFETY_M < m["min_separation_m"] <= own_min + 1e-6
    assert m["containment_error_rms_m"] < 0.2  # includes the climb from the ground
    assert m["containment_error_max_steady_m"] < 0.05
    assert m["tracking_error_rms_m"] < 0.05
    assert m["hull_inside_fraction"] > 0.9
    assert m["real_time_factor"] > 0.0 and m["wall_time_s"] > 0.0
    assert "## Failures" in (out / "report.md").read_text()

    # progress: phases and live errors, no placeholder time before the first sample
    # (the takeoff lasts 3 s of simulated time, possibly between two 2 s progress lines)
    for phase in ("waiting for links", "mission:", "landed:"):
        assert phase in h.stderr, phase
    assert "max error containment" in h.stderr
    assert "-1000000" not in h.stderr

    assert_nothing_left(out, processes)


# -- b: determinism --------------------------------------------------------------------------


def _rows_until_all_down(path: Path, ids: tuple[str, ...]) -> list[str]:
    """states.csv up to the first sample after the mission where every drone is disarmed.

    After that sample the companions exit, and what the bridge writes next depends on wall
    time: it waits ``lockstep_timeout_s`` for the answers of companions that are gone, then
    runs free until the harness's SIGINT reaches it. Everything before it is lockstep.
    """
    lines = path.read_text().splitlines()
    header, rows = lines[0].split(","), lines[1:]
    col = {name: k for k, name in enumerate(header)}
    down: dict[str, set[str]] = {}
    for k, line in enumerate(rows):
        f = line.split(",")
        t = float(f[col["t"]])
        if t - START_AT_S > MISSION_S and f[col["armed"]] == "0":
            down.setdefault(f[col["t"]], set()).add(f[col["vehicle"]])
            if down[f[col["t"]]] == set(ids):
                return lines[: k + 2]
    raise AssertionError(f"{path}: the drones never all disarmed after the mission")


def test_two_lockstep_runs_write_the_same_ground_truth(flown, harnesses, tmp_path):
    first, config, _, _ = flown
    assert first.proc.returncode == 0, first.stderr[-3000:]
    second = fly(harnesses, config, tmp_path / "again")  # same file, same ports, again
    assert second.proc.returncode == 0, second.stderr[-3000:]
    ids = ("L1", "L2", "F1")
    a = _rows_until_all_down(first.out / "bridge" / "states.csv", ids)
    b = _rows_until_all_down(second.out / "bridge" / "states.csv", ids)
    assert len(a) > 50 * (START_AT_S + MISSION_S) * 3  # the whole flight, every vehicle
    assert a == b
    # and so is everything scored from it
    ma = json.loads((first.out / "metrics.json").read_text())
    mb = json.loads((second.out / "metrics.json").read_text())
    for key in ("min_separation_m", "containment_error_rms_m", "tracking_error_rms_m", "iae"):
        assert ma[key] == mb[key], key
    assert_nothing_left(second.out, json.loads((second.out / "processes.json").read_text()))


# -- c: a companion killed in flight ---------------------------------------------------------

KILL_AT_S = 5.0


def test_killed_follower_falls_back_to_hold_and_the_fleet_flies_on(tmp_path, port_block, harnesses):
    config = four_vehicles(tmp_path / "fleet.toml", port_block())
    h = fly(harnesses, config, tmp_path / "run", "--kill", f"F1@{KILL_AT_S:g}")
    out = h.out
    assert h.proc.returncode == 1, h.stderr[-3000:]  # a vehicle lost: a safety verdict
    assert "Traceback" not in h.stderr and "killed F1's companion" in h.stderr

    processes = json.loads((out / "processes.json").read_text())
    killed = processes["companions"]["F1"]
    assert killed["exit_code"] == -signal.SIGKILL
    # due at 5 s by the ground truth's tail (flushed once a second), silent from the first tick
    # it did not answer (the bridge's log): that is when the drone was lost
    assert KILL_AT_S <= killed["killed_at_s"] <= killed["silent_from_s"]
    t_kill = killed["silent_from_s"]
    assert t_kill < KILL_AT_S + 2.0
    for vid in ("L1", "L2", "F2"):
        assert processes["companions"][vid]["exit_code"] == 0, vid

    m = json.loads((out / "metrics.json").read_text())
    assert (
        f"F1: companion killed at t = {t_kill:.2f} s (vehicle lost to the fleet)" in m["failures"]
    )
    assert len(m["failures"]) == 1, m["failures"]  # nothing else went wrong
    report = (out / "report.md").read_text()
    assert "## Failures" in report and "F1: companion killed" in report
    assert m["collisions"] == 0 and m["safety_filter"] == "cbf"

    truth = ground_truth(out)
    times = sorted(truth)
    kill_bridge_t = START_AT_S + t_kill
    modes = [(t, truth[t]["F1"]["mode"]) for t in times if t >= kill_bridge_t]
    hold = [t for t, mode in modes if mode == "HOLD"]
    assert hold, "F1 never left OFFBOARD"
    # COM_OF_LOSS_T = 0.3 s after its last setpoint (+ the 20 ms ground-truth sampling)
    assert 0.3 - 1e-6 <= hold[0] - kill_bridge_t <= 0.36 + 1e-6, (hold[0], kill_bridge_t)
    assert all(mode == "HOLD" for t, mode in modes if t >= hold[0])  # and stays in Hold
    last = truth[times[-1]]["F1"]
    assert last["armed"] == "1" and last["landed"] == "0"  # hovering, not falling or landing

    # The real drone stays inside the ball the others' filter assumed (barrier.silent_reach
    # from the last state heard, a tick before the first unanswered one; 1 cm for that tick
    # and the ground truth's 20 ms sampling).
    settings = parse_safety_section(load_fleet_config(config))
    first = truth[min(t for t in times if t >= kill_bridge_t)]["F1"]
    p_kill = pos(first)
    v0 = dist(tuple(float(first[k]) for k in ("vx", "vy", "vz")), (0.0, 0.0, 0.0))
    a0 = dist(tuple(float(first[k]) for k in ("ax_cmd", "ay_cmd", "az_cmd")), (0.0, 0.0, 0.0))
    a0 = a0 if math.isfinite(a0) else 4.0  # no setpoint recorded: the acceleration limit
    for t in times:
        if t >= kill_bridge_t:
            age = np.array([t - kill_bridge_t + 0.02])
            reach = silent_reach(settings, age, np.array([v0]), np.array([a0]))[0][0]
            assert dist(pos(truth[t]["F1"]), p_kill) <= 0.01 + reach, (t, reach)

    # The others keep formation and containment to the end of the mission, and every pair
    # (the hovering F1 included) stays apart, landing included.
    flying = [t for t in times if kill_bridge_t <= t <= START_AT_S + MISSION_S]
    worst = {"L1": 0.0, "L2": 0.0, "F2": 0.0}
    for t in flying:
        l1, l2, f2 = (pos(truth[t][v]) for v in ("L1", "L2", "F2"))
        worst["L1"] = max(worst["L1"], dist(l1, (2.4, 0.0, 1.0)))
        worst["L2"] = max(worst["L2"], dist(l2, (-2.4, 0.0, 1.0)))
        worst["F2"] = max(worst["F2"], dist(f2, mid(l1, l2)))
        assert truth[t]["F2"]["mode"] == "OFFBOARD"
    assert max(worst.values()) < 0.05, worst
    sep, pair, at = min_separation(truth, ("L1", "L2", "F1", "F2"), since=START_AT_S + 3.0)
    assert sep > SAFETY_M, (sep, pair, at)
    after, _, _ = min_separation(truth, ("L1", "L2", "F1", "F2"), since=kill_bridge_t)
    assert after > SAFETY_M
    for vid in ("L1", "L2", "F2"):  # the fleet noticed the loss
        events = next(Path(processes["companions"][vid]["flight_log_dir"]).glob("*.events.csv"))
        assert "mesh_lost,F1" in events.read_text(), vid

    assert_nothing_left(out, processes)


# -- d: Ctrl-C -------------------------------------------------------------------------------


def _mission_time(out: Path) -> float:
    with contextlib.suppress(OSError, ValueError, IndexError):
        with (out / "bridge" / "states.csv").open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 2000))
            lines = fh.read().decode().splitlines()
        return float(lines[-2].split(",", 1)[0]) - START_AT_S
    return -math.inf


def test_ctrl_c_mid_flight_stops_every_process_and_frees_every_port(
    tmp_path, port_block, harnesses
):
    # a long mission: on a quiet host lockstep flies 10 s in about 2 s of wall time, and the
    # interrupt must land mid-flight
    config = three_vehicles(tmp_path / "fleet.toml", port_block(), mission_s=120.0)
    out = tmp_path / "run"
    h = harnesses(config, out)
    deadline = time.monotonic() + 180.0
    while _mission_time(out) < 2.0:  # airborne, in the takeoff
        assert h.proc.poll() is None, h.proc.communicate()
        assert time.monotonic() < deadline, "the fleet never took off"
        time.sleep(0.1)
    running = json.loads((out / "processes.json").read_text())
    pids = [e["pid"] for e in running["companions"].values()] + [running["bridge"]["pid"]]
    assert all(_alive(p) for p in pids)

    sent = time.monotonic()
    h.proc.send_signal(signal.SIGINT)
    code = h.wait(60)
    took = time.monotonic() - sent
    assert code == 130, h.stderr[-3000:]
    assert h.stderr.strip().splitlines()[-1] == "fleet: interrupted"
    assert "Traceback" not in h.stderr
    # Each companion hands its drone to Hold (≤ 5 s by its own bound; the bridge waits 2 s for
    # the answers of those already gone), then the bridge stops: 4-8 s measured on this
    # two-core box at load 20, 16 s at load 38 (the bridge's own shutdown then took 10 s). A
    # hang shows in the exit codes below (a companion SIGKILLed after the 15 s grace exits -9,
    # a bridge after 20 s too); the time is a ceiling, not the test of promptness.
    assert took < 30.0, took

    processes = json.loads((out / "processes.json").read_text())
    assert processes["bridge"]["pid"] == running["bridge"]["pid"]
    for vid, entry in processes["companions"].items():
        assert entry["pid"] == running["companions"][vid]["pid"]
        assert entry["exit_code"] == 130, (vid, entry)  # handed over and exited, not killed
    assert processes["bridge"]["exit_code"] == 0
    assert 0.0 < processes["teardown_s"]["companions"] <= processes["teardown_s"]["total"]
    assert_nothing_left(out, processes)
    assert not (out / "metrics.json").exists()  # an interrupted run is not scored


# -- e: bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--kill", "F1"], "fleet: error: --kill: expected ID@SECONDS, got 'F1'"),
        (["--kill", "F1@soon"], "fleet: error: --kill: expected ID@SECONDS, got 'F1@soon'"),
        (["--kill", "F1@-2"], "fleet: error: --kill: expected ID@SECONDS, got 'F1@-2'"),
        (["--kill", "@3"], "fleet: error: --kill: expected ID@SECONDS, got '@3'"),
        (
            ["--kill", "F9@3"],
            "fleet: error: --kill: unknown vehicle 'F9' (vehicles: L1, L2, F1)",
        ),
        (
            ["--timeout", "0"],
            "fleet sitl: error: argument --timeout: must be a finite number > 0, got '0' "
            "(see fleet sitl --help)",
        ),
        (
            ["--timeout", "-5"],
            "fleet sitl: error: argument --timeout: must be a finite number > 0, got '-5' "
            "(see fleet sitl --help)",
        ),
        (
            ["--timeout", "nan"],
            "fleet sitl: error: argument --timeout: must be a finite number > 0, got 'nan' "
            "(see fleet sitl --help)",
        ),
        (
            ["--autopilot", "px4", "--lockstep", "--px4", "/nowhere"],
            "fleet: error: --autopilot px4 runs in real time only (PX4 SIH keeps its own clock)",
        ),
        (
            ["--autopilot", "px4"],
            "fleet: error: --autopilot px4 needs --px4 BUILD_DIR (or PX4_SITL_BUILD)",
        ),
        (["--px4", "/nowhere"], "fleet: error: --px4 needs --autopilot px4"),
        (
            ["--autopilot", "px4", "--px4", "/nowhere"],
            "fleet: error: --px4 /nowhere: no executable bin/px4 there (build PX4 SITL with "
            "../shared/tools/build_px4.sh SRC REPOS; BUILD_DIR is SRC/build/px4_sitl_default)",
        ),
        (
            ["--autopilot", "px4", "--netns", "--px4", "/nowhere"],
            "fleet: error: --autopilot px4 does not run in network namespaces (--netns)",
        ),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path, args, message):
    config = three_vehicles(tmp_path / "fleet.toml", PORT_RANGE[0])  # never bound
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config), "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if k != "PX4_SITL_BUILD"}
    proc = subprocess.run(
        [*argv, *args], cwd=REPO, capture_output=True, text=True, timeout=60, env=env
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == message
    assert proc.stdout == ""
    assert not out.exists()  # refused before anything was started or written


def test_missing_config_is_a_one_line_error(tmp_path):
    out = tmp_path / "run"
    missing = tmp_path / "nowhere.toml"
    proc = subprocess.run(
        [sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(missing), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert (
        proc.stderr.strip() == f"fleet: error: {missing}: cannot read (No such file or directory)"
    )
    assert not out.exists()


def test_a_taken_fleet_port_is_refused_in_one_line_before_anything_starts(
    tmp_path, port_block, harnesses
):
    base = port_block()
    config = three_vehicles(tmp_path / "fleet.toml", base)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", base + 20))  # L1's bridge port, taken
        h = fly(harnesses, config, tmp_path / "run", timeout=240)
    assert h.proc.returncode == 3, h.stderr[-3000:]
    assert "Traceback" not in h.stderr
    assert h.stderr.strip() == f"fleet: error: ports already in use: L1 127.0.0.1:{base + 20}"
    assert not (tmp_path / "run").exists()  # no bridge, no companion, no run directory
    assert processes_of(tmp_path / "run") == []
