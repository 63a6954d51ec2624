"""The lockstep clock of docs/lockstep.md with real processes and a pymavlink companion.

Time advances only when the attached companion answers; two runs with the same scripted
companion write byte-identical ground truth; a companion that stops answering is detached after
``lockstep_timeout_s`` and the simulation goes on without it, until it answers again.
"""

from __future__ import annotations

import csv
import math
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.params import int32_to_wire, wire_to_int32
from sitl_bridge.autopilot.timesync import LOCKSTEP_EPOCH_UNIX_US
from tests.integration import test_bridge_support as support
from tests.integration.test_bridge_support import LockstepCompanion, write_fleet

bridges = support.bridges  # the fixture that starts (and always stops) bridges

NAN = math.nan
STEP_MS = 20  # controller.rate_hz = 50


def test_time_advances_only_as_the_companion_answers(tmp_path, bridges):
    fleet = write_fleet(tmp_path, sitl={"lockstep_timeout_s": 5.0})
    bridges(fleet, "--lockstep")
    companion = LockstepCompanion(fleet)
    companion.attach()
    last = companion.run(200)
    assert last == 200  # every 20 ms tick, none skipped
    assert companion.answered == 200 // STEP_MS + 1

    seen = []
    deadline = time.monotonic() + 1.0  # silence, well below the 5 s timeout
    while time.monotonic() < deadline:
        msg = companion.client.recv(0.1)
        if msg is not None and hasattr(msg, "time_boot_ms"):
            seen.append(msg.time_boot_ms)
    assert seen and max(seen) == last + STEP_MS  # the unanswered tick (re-sent), nothing later
    tick = companion.next_tick(2.0)
    assert tick.time_boot_ms == last + STEP_MS
    companion.answer(tick)
    assert companion.next_tick(2.0).time_boot_ms == last + 2 * STEP_MS

    companion.run(1200)
    sys_time = companion.client.wait_for("SYSTEM_TIME", 5.0, keep=False)
    assert sys_time is None or (
        sys_time.time_unix_usec == LOCKSTEP_EPOCH_UNIX_US + sys_time.time_boot_ms * 1000
    )


def _script(t_ms: int, client):
    """Arm, take off, fly an acceleration doublet in OFFBOARD, land: all stamped on ticks."""
    if t_ms == 1500:
        client.command(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    elif t_ms == 1600:
        client.command(1, mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)
    elif t_ms == 7000:
        client.command(1, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    elif t_ms == 12000:
        client.command(1, mavlink.MAV_CMD_NAV_LAND, *[NAN] * 7)
    north = 1.0 if 7000 <= t_ms < 9000 else -1.0 if 9000 <= t_ms < 11000 else 0.0
    return (NAN,) * 6 + (north, 0.0, 0.0, NAN, NAN)


def _run_scripted(tmp_path, bridges, name: str) -> str:
    base = tmp_path / name
    base.mkdir()
    fleet = write_fleet(base)
    out = base / "run"
    proc = bridges(fleet, "--lockstep", "--duration", "16", "--out", str(out))
    companion = LockstepCompanion(fleet, script=_script)
    companion.attach()
    companion.run(15980)
    tick = companion.next_tick(5.0)  # the last tick (t = 16 s): answering it ends the run
    companion.answer(tick)
    deadline = time.monotonic() + 20.0
    while proc.proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.proc.returncode == 0, proc.stderr()
    companion.client.close()
    return (out / "states.csv").read_text()


def test_two_lockstep_runs_write_identical_ground_truth(tmp_path, bridges):
    first = _run_scripted(tmp_path, bridges, "a")
    second = _run_scripted(tmp_path, bridges, "b")
    assert first == second
    rows = list(csv.DictReader(first.splitlines()))
    assert len(rows) == 16 * 50 + 1  # [sim] record_hz = 50, t = 0 included
    modes = {r["mode"] for r in rows}
    assert {"HOLD", "TAKEOFF", "OFFBOARD", "LAND"} <= modes
    assert max(float(r["z"]) for r in rows) > 2.2
    assert max(float(r["vy"]) for r in rows) > 0.8  # ENU y is north: the doublet flew
    at_land = next(r for r in rows if r["t"] == "12.000")
    assert rows[-1]["mode"] == "LAND" and float(rows[-1]["z"]) < float(at_land["z"]) - 1.0


def test_silent_companion_is_detached_and_the_sim_goes_on(tmp_path, bridges):
    fleet = write_fleet(tmp_path, sitl={"lockstep_timeout_s": 0.5})
    proc = bridges(fleet, "--lockstep", "--out", str(tmp_path / "run"))
    companion = LockstepCompanion(fleet)
    companion.attach()
    last = companion.run(400)
    stalled_at = time.monotonic()
    latest = last
    while time.monotonic() - stalled_at < 3.0:  # keep listening, stop answering
        msg = companion.client.recv(0.1)
        if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
            latest = max(latest, msg.time_boot_ms)
    assert latest > last + 1000, "the simulation waited for a detached companion"
    assert "detached" in proc.stderr()

    companion.client.flush()  # what queued meanwhile is old: answer a fresh tick to come back
    tick = companion.next_tick(2.0)
    companion.answer(tick)
    companion.run(companion.last_ms + 10 * STEP_MS)
    resumed = companion.last_ms
    time.sleep(0.3)  # below the timeout: the clock is gated again, it waits at the next tick
    seen = [m.time_boot_ms for m in companion.client.drain(0.1) if hasattr(m, "time_boot_ms")]
    assert seen and max(seen) == resumed + STEP_MS


def test_a_late_companion_can_set_up_before_its_first_answer(tmp_path, bridges):
    fleet = write_fleet(tmp_path)
    bridges(fleet, "--lockstep")
    time.sleep(1.0)  # the clock waits at t = 0 for a companion that is not there yet
    companion = LockstepCompanion(fleet)
    hb = companion.client.heartbeat_state(1, 5.0)  # still announced, so a udpin side finds it
    assert hb is not None
    companion.attach()
    assert companion.client.wait_for("GPS_GLOBAL_ORIGIN", 3.0) is not None  # attach burst
    companion.client.send(
        mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", int32_to_wire(5), 6)
    )
    echo = companion.client.wait_for(
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OBL_RC_ACT", 3.0
    )
    assert echo is not None and wire_to_int32(echo.param_value) == 5  # served, no answer yet
    tick = companion.next_tick(3.0)
    assert tick.time_boot_ms == 0  # and time has not moved
    companion.answer(tick)
    assert companion.next_tick(3.0).time_boot_ms == STEP_MS
