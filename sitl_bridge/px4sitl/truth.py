"""PX4 SIH's own ground truth to ``states.csv``, in the bridge's format, while the fleet flies.

SIH streams HIL_STATE_QUATERNION (its simulated vehicle, not the EKF's estimate) and
HIL_ACTUATOR_CONTROLS from UDP 19450 + k to 19410 + k. One thread listens on every instance's
port, asks for HIL_STATE_QUATERNION at 50 Hz and EXTENDED_SYS_STATE at 10 Hz
(SET_MESSAGE_INTERVAL), and writes rows on a common 50 Hz grid of *host* time: each PX4 boots
its own clock, and PX4 leaves HIL_STATE_QUATERNION's ``time_usec`` at 0, so samples are stamped
on arrival (loopback, milliseconds) and interpolated onto the grid. ``t`` is seconds since the
recorder started; :meth:`TruthRecorder.boot_offsets` places each PX4's boot on it from
SYSTEM_TIME (lower envelope of arrival - ``time_boot_ms``).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.config import FleetConfig
from sitl_bridge.bridge.truth import FLUSH_EVERY_S, HEADER
from sitl_bridge.px4sitl.instance import PORT_BASES, instances_of

GRID_S = 0.02
"""Row spacing of states.csv (the bridge's record_hz = 50)."""
STALE_S = 1.0
"""A vehicle silent this long no longer holds the others' rows back."""
SIH_T_MAX_N = 5.0
"""SIH_T_MAX: thrust of one rotor at full command (the thrust column is the sum, newtons)."""
_REQUESTS = (
    (mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50.0),
    # px4-rc.mavlink streams it at 200 Hz on this port; rows sample the motors at 50 Hz, and
    # eight vehicles' 1,600 messages a second parsed in Python starved the thread under load
    (mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, 50.0),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0),
    (mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 2.0),
)
DRAIN_PER_PASS = 64
"""Datagrams read from one instance's socket before the others (and the rows) get their turn:
a socket that always has data must not keep the thread from writing."""


@dataclass
class _Vehicle:
    vid: str
    role: str
    index: int
    parser: mavlink.MAVLink
    sock: socket.socket
    peer: tuple[str, int] | None = None
    offset_s: float = math.inf
    """min(arrival monotonic - SYSTEM_TIME.time_boot_ms): host monotonic time of its boot."""
    samples: deque = field(default_factory=lambda: deque(maxlen=16))
    """(t since the recorder's epoch, state vector) of the newest HIL_STATE_QUATERNIONs."""
    last_arrival: float = 0.0
    mode: str = "UNKNOWN"
    armed: int = 0
    landed: int = 1
    motors: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    requested: bool = False


class TruthRecorder:
    """Listens to every instance's ground-truth port; a thread until :meth:`close`."""

    def __init__(self, config: FleetConfig, path: Path) -> None:
        self.config = config
        self.path = path
        self.epoch = time.monotonic()
        self.epoch_unix = time.time()
        self.rows = 0
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self.vehicles: list[_Vehicle] = []
        instances = instances_of(config)
        port = PORT_BASES["truth"]
        try:
            for v in config.vehicles:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sel.register(sock, selectors.EVENT_READ, len(self.vehicles))
                parser = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
                parser.robust_parsing = True
                self.vehicles.append(_Vehicle(v.id, v.role.value, v.index, parser, sock))
                port = PORT_BASES["truth"] + instances[v.id]
                sock.bind(("127.0.0.1", port))
                sock.setblocking(False)
        except OSError as exc:
            self._close_sockets()
            raise OSError(f"ground-truth port {port}: {exc}") from None
        self._fh = path.open("w", encoding="utf-8", newline="")
        self._fh.write(HEADER + "\n")
        self._next_t = math.nan
        self._flushed = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="px4-truth", daemon=True)
        self._thread.start()

    # -- state of the instances, for the harness ---------------------------------------------

    def heard(self, index: int) -> bool:
        """Vehicle ``index`` (fleet order) has sent ground truth."""
        return bool(self.vehicles[index].samples)

    def boot_offsets(self) -> dict[str, float | None]:
        """Per vehicle, where its PX4's boot (time 0) sits on this recorder's ``t`` axis."""
        return {
            v.vid: (v.offset_s - self.epoch) if math.isfinite(v.offset_s) else None
            for v in self.vehicles
        }

    # -- the thread --------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(timeout=0.05):
                self._receive(self.vehicles[key.data])
            self._write_due()
            if time.monotonic() - self._flushed >= FLUSH_EVERY_S:
                self._fh.flush()
                self._flushed = time.monotonic()

    def _receive(self, v: _Vehicle) -> None:
        for _ in range(DRAIN_PER_PASS):
            try:
                data, addr = v.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            now = time.monotonic()
            v.peer = addr
            try:
                msgs = v.parser.parse_buffer(data) or []
            except mavlink.MAVError:
                msgs = []
            for msg in msgs:
                self._handle(v, msg, now)

    def _handle(self, v: _Vehicle, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "HIL_STATE_QUATERNION":
            # PX4 leaves time_usec 0 in this stream: the sample is stamped on arrival
            v.samples.append((now - self.epoch, self._state(msg)))
            v.last_arrival = now
            if not v.requested:
                self._request_streams(v)
        elif kind == "SYSTEM_TIME":
            v.offset_s = min(v.offset_s, now - msg.time_boot_ms * 1e-3)
        elif kind == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            v.mode = mavutil.interpret_px4_mode(msg.base_mode, msg.custom_mode)
            v.armed = int(bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
        elif kind == "EXTENDED_SYS_STATE":
            v.landed = int(msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
        elif kind == "HIL_ACTUATOR_CONTROLS":
            v.motors = tuple(float(c) for c in msg.controls[:4])  # type: ignore[assignment]

    def _state(self, msg) -> np.ndarray:
        """[x y z yaw vx vy vz roll pitch] world ENU from one HIL_STATE_QUATERNION."""
        lla = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        pos = frames.geodetic_to_enu(self.config.fleet.origin, lla)
        vel = frames.ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]) * 0.01)
        q = frames.quat_ned_frd_to_enu_flu(np.array(msg.attitude_quaternion, dtype=float))
        roll, pitch, yaw = frames.quat_to_euler(q)
        return np.array([*pos, yaw, *vel, roll, pitch])

    def _request_streams(self, v: _Vehicle) -> None:
        v.requested = True
        for msg_id, hz in _REQUESTS:
            packet = v.parser.command_long_encode(
                v.index + 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz,
                0, 0, 0, 0, 0,
            )  # fmt: skip
            with contextlib.suppress(OSError):
                v.sock.sendto(packet.pack(v.parser), v.peer)

    def _write_due(self) -> None:
        """Rows for every grid time all live vehicles have passed."""
        live = [v for v in self.vehicles if v.samples]
        if not live:
            return
        now = time.monotonic()
        if math.isnan(self._next_t):
            self._next_t = math.ceil(min(v.samples[-1][0] for v in live) / GRID_S) * GRID_S
        while True:
            g = self._next_t
            if g > now - self.epoch:
                return  # never ahead of the clock: with every vehicle silent for STALE_S
                # nobody is waited for, and this loop used to spin here for ever
            waiting = [v for v in live if v.samples[-1][0] < g and now - v.last_arrival < STALE_S]
            if waiting:
                return
            for v in live:
                state = _interpolate(v.samples, g)
                if state is not None:
                    self._row(g, v, state)
            self._next_t = round(g + GRID_S, 6)

    def _row(self, t: float, v: _Vehicle, s: np.ndarray) -> None:
        x, y, z, yaw, vx, vy, vz, roll, pitch = (float(a) for a in s)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))
        thrust = SIH_T_MAX_N * sum(v.motors)
        m = ",".join(f"{u:.4g}" for u in v.motors)
        nan = ",".join(["nan"] * 11)
        self._fh.write(
            f"{t:.3f},{v.vid},{x:.6g},{y:.6g},{z:.6g},{yaw:.6g},{vx:.6g},{vy:.6g},{vz:.6g},"
            f"{v.role},{v.mode},{v.armed},{v.landed},{roll:.5g},{pitch:.5g},{thrust:.5g},{m},"
            f"{nan},0,0,0,{tilt:.5g}\n"
        )
        self.rows += 1

    def close(self) -> None:
        """Stop the thread, write what is due, close the file and every socket."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(5.0)
        with contextlib.suppress(ValueError):
            self._fh.flush()
        self._fh.close()
        self._close_sockets()

    def _close_sockets(self) -> None:
        for v in self.vehicles:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(v.sock)
            v.sock.close()
        self._sel.close()


def _interpolate(samples: deque, t: float) -> np.ndarray | None:
    """State at ``t`` between the two samples around it (yaw across the ±pi cut)."""
    items = list(samples)
    for (t0, s0), (t1, s1) in itertools.pairwise(items):
        if t0 <= t <= t1:
            w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
            out = s0 + w * (s1 - s0)
            out[3] = frames.wrap_angle(s0[3] + w * frames.wrap_angle(s1[3] - s0[3]))
            return out
    return None
