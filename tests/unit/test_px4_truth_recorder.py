"""The PX4 ground-truth recorder keeps writing while one instance floods its port.

PX4 SITL streams HIL_ACTUATOR_CONTROLS at 200 Hz on the SIH port next to HIL_STATE_QUATERNION
(``px4-rc.mavlink``). The recorder read each socket until it was empty, so on a loaded box a
socket that never emptied kept its thread from writing rows: a 4-vehicle run beside a 2-worker
sweep recorded 2.5 s of truth and could not be scored. Real UDP sockets on the recorder's PX4
ports (19410 + instance), senders encoding with pymavlink.
"""

from __future__ import annotations

import csv
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.config.loader import parse_fleet_config
from sitl_bridge.px4sitl.instance import PORT_BASES
from sitl_bridge.px4sitl.truth import TruthRecorder
from tests.conftest import minimal_fleet

FLOOD_S = 2.0
FLOOD = """
import socket, sys, time
from pymavlink.dialects.v20 import common as mavlink
mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
packet = mav.hil_actuator_controls_encode(0, [0.5] * 16, 0, 0).pack(mav)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    for _ in range(500):
        s.sendto(packet, ("127.0.0.1", 19410))
"""


def _ports_free(n: int) -> bool:
    for k in range(n):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", PORT_BASES["truth"] + k))
            except OSError:
                return False
    return True


def _state(mav: mavlink.MAVLink, origin) -> bytes:
    lat, lon, alt = origin.lat_deg, origin.lon_deg, origin.alt_m
    msg = mav.hil_state_quaternion_encode(
        0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        int(lat * 1e7), int(lon * 1e7), int((alt + 1.0) * 1e3), 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    return msg.pack(mav)


def test_rows_keep_coming_for_every_vehicle_while_one_port_is_flooded(tmp_path) -> None:
    config = parse_fleet_config(minimal_fleet())
    n = len(config.vehicles)
    if not _ports_free(n):
        pytest.fail("PX4 truth ports 19410.. are taken (a PX4 fleet running?)")
    recorder = TruthRecorder(config, tmp_path / "states.csv")
    stop = threading.Event()
    senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    requests: list[bytes] = []

    def stream(k: int) -> None:  # one PX4's HIL_STATE_QUATERNION at 50 Hz
        mav = mavlink.MAVLink(None, srcSystem=k + 1, srcComponent=1)
        while not stop.is_set():
            senders[k].sendto(_state(mav, config.fleet.origin), ("127.0.0.1", 19410 + k))
            time.sleep(0.02)

    threads = [threading.Thread(target=stream, args=(k,)) for k in range(n)]
    flood = None
    try:
        for t in threads:
            t.start()
        # vehicle 0's port never empties: another process (no shared GIL) sends flat out
        flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(FLOOD_S)])
        flood.wait(FLOOD_S + 30)
        senders[0].settimeout(0.5)
        while True:  # what the recorder asked of vehicle 0's PX4
            try:
                requests.append(senders[0].recv(512))
            except OSError:
                break
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
            flood.wait()
        stop.set()
        for t in threads:
            t.join(5)
        recorder.close()
        for s in senders:
            s.close()
    with (tmp_path / "states.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    per_vehicle = {v.id: sum(1 for r in rows if r["vehicle"] == v.id) for v in config.vehicles}
    # the 50 Hz grid over most of the flood, for every vehicle, the flooded one too
    assert min(per_vehicle.values()) >= 0.5 * FLOOD_S / 0.02, per_vehicle
    assert any(float(r["motor_0"]) == 0.5 for r in rows if r["vehicle"] == "L1")
    parser = mavlink.MAVLink(None)
    asked = {}
    for data in requests:
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG":
                asked[int(m.param1)] = m.param2
    assert asked.get(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS) == 1e6 / 50.0  # not 200 Hz


def test_a_fleet_wide_silence_longer_than_the_stale_time_does_not_stop_the_recorder(tmp_path):
    """Every PX4 quiet for 1.5 s (a loaded box at the companions' start): with nobody left to
    wait for, the row loop ran ahead of the clock for ever and the run could not be scored."""
    config = parse_fleet_config(minimal_fleet())
    n = len(config.vehicles)
    if not _ports_free(n):
        pytest.fail("PX4 truth ports 19410.. are taken (a PX4 fleet running?)")
    recorder = TruthRecorder(config, tmp_path / "states.csv")
    mavs = [mavlink.MAVLink(None, srcSystem=k + 1, srcComponent=1) for k in range(n)]
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for k in range(n):
                out.sendto(_state(mavs[k], config.fleet.origin), ("127.0.0.1", 19410 + k))
            time.sleep(0.02)

    try:
        send_for(0.5)
        time.sleep(1.5)  # longer than STALE_S: every vehicle stale
        resumed = time.monotonic() - recorder.epoch
        send_for(1.0)
        time.sleep(0.2)
    finally:
        recorder.close()
        out.close()
    with (tmp_path / "states.csv").open() as fh:
        after = [r for r in csv.DictReader(fh) if float(r["t"]) > resumed + 0.1]
    for v in config.vehicles:
        assert sum(1 for r in after if r["vehicle"] == v.id) >= 20, (v.id, len(after))
