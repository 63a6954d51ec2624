"""A small blocking pymavlink client for one autopilot endpoint: probes, tests, benchmarks.

It binds a UDP port (the companion's, e.g. 14540+k, or any free one) and talks to the autopilot's
port; with a key it signs what it sends. While waiting for one message it keeps the *events* that
came in between (acks, STATUSTEXT, PARAM_VALUE, ...) for a later wait, but never streamed
telemetry: a wait for a stream always returns a fresh sample, not one from the backlog.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.signing import signing_timestamp
from sitl_bridge.autopilot.streams import GCS_RATES_HZ, ONBOARD_RATES_HZ

NAN = math.nan
STREAMED = frozenset(ONBOARD_RATES_HZ) | frozenset(GCS_RATES_HZ)
"""Message types the backlog never keeps (they are streamed; wait for a fresh one instead)."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody holds right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class MavClient:
    """Blocking MAVLink 2 client: ``send``, ``recv``, ``wait_for`` and command helpers."""

    def __init__(
        self,
        autopilot: tuple[str, int],
        listen_port: int = 0,
        sysid: int = 255,
        compid: int = 190,
        key: bytes | None = None,
    ) -> None:
        self.autopilot = autopilot
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", listen_port))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.set_key(key)
        self.backlog: list = []

    # -- plumbing -------------------------------------------------------------------------

    def write(self, buf: bytes) -> None:  # pymavlink's file interface
        self.sock.sendto(buf, self.autopilot)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.autopilot)

    def set_key(self, key: bytes | None) -> None:
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = key is not None
        s.timestamp = signing_timestamp()
        s.allow_unsigned_callback = (lambda _m, _i: True) if key is not None else None

    def close(self) -> None:
        self.sock.close()

    def _read(self, timeout: float) -> list:
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            data, _ = self.sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            return []
        msgs = self.mav.parse_buffer(data) or []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def recv(self, timeout: float = 1.0):
        """The next message (from the backlog first), or None after ``timeout``."""
        if self.backlog:
            return self.backlog.pop(0)
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            msgs = self._read(left)
            if msgs:
                self.backlog.extend(m for m in msgs[1:] if m.get_type() not in STREAMED)
                return msgs[0]
        return None

    def flush(self, keep_events: bool = False) -> int:
        """Discard what the socket has queued (after a sleep it is all old); how many datagrams.

        ``keep_events``: parse it instead and keep the events (acks, texts) in the backlog.
        """
        self.sock.setblocking(False)
        count = 0
        try:
            while True:
                data, _ = self.sock.recvfrom(65535)
                count += 1
                if keep_events:
                    msgs = self.mav.parse_buffer(data) or []
                    self.backlog.extend(
                        m for m in msgs if m.get_type() not in STREAMED | {"BAD_DATA"}
                    )
        except (BlockingIOError, InterruptedError):
            pass
        finally:
            self.sock.setblocking(True)
        return count

    def fresh(self, kind: str, timeout: float = 3.0):
        """The first ``kind`` sent after now (queued, older ones are discarded)."""
        self.flush()
        return self.wait_for(kind, timeout, keep=False)

    def drain(self, seconds: float = 0.0) -> list:
        """Everything that arrives within ``seconds`` (plus the backlog)."""
        out, self.backlog = self.backlog, []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            out.extend(self._read(min(left, 0.05)))
        return out

    def wait_for(self, kind: str | Callable, timeout: float = 5.0, keep: bool = True):
        """First message of type ``kind`` (or matching a predicate); None after ``timeout``.

        Non-matching messages stay in the backlog when ``keep`` (for a later wait), else dropped.
        """
        match = (lambda m: m.get_type() == kind) if isinstance(kind, str) else kind
        skipped = []
        deadline = time.monotonic() + timeout
        found = None
        pending, self.backlog = self.backlog, []
        for m in pending:
            if found is None and match(m):
                found = m
            else:
                skipped.append(m)
        while found is None and (left := deadline - time.monotonic()) > 0:
            for m in self._read(left):
                if found is None and match(m):
                    found = m
                else:
                    skipped.append(m)
        if keep:
            self.backlog = [m for m in skipped if m.get_type() not in STREAMED] + self.backlog
        return found

    # -- helpers --------------------------------------------------------------------------

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_GCS) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        )

    def command(self, target: int, command: int, *params: float, target_component: int = 1):
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(
            mavlink.MAVLink_command_long_message(target, target_component, command, 0, *p[:7])
        )

    def command_acks(self, target: int, command: int, *params: float, n: int = 1, timeout=3.0):
        """Send a command and collect up to ``n`` COMMAND_ACKs for it (fewer after ``timeout``).

        Acks of the same command that were already queued are old: they are dropped first.
        """
        self.flush(keep_events=True)
        self.drop_acks(command)
        self.command(target, command, *params)
        acks = []
        deadline = time.monotonic() + timeout
        while len(acks) < n and (left := deadline - time.monotonic()) > 0:
            ack = self.wait_for(
                lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, left, keep=True
            )
            if ack is None:
                break
            acks.append(ack)
        return acks

    def drop_acks(self, command: int) -> None:
        self.backlog = [
            m for m in self.backlog if not (m.get_type() == "COMMAND_ACK" and m.command == command)
        ]

    def set_mode(self, target: int, main: int, sub: int = 0, n: int = 2, timeout: float = 3.0):
        return self.command_acks(
            target, mavlink.MAV_CMD_DO_SET_MODE, 129, main, sub, n=n, timeout=timeout
        )

    def setpoint(self, target: int, mask: int, values=(NAN,) * 11, time_boot_ms: int = 0, frame=1):
        x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate = values
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                time_boot_ms, target, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate
            )
        )

    def heartbeat_state(self, sysid: int, timeout: float = 3.0):
        """The next HEARTBEAT of ``sysid`` (compid 1)."""
        return self.wait_for(
            lambda m: (
                m.get_type() == "HEARTBEAT"
                and m.get_srcSystem() == sysid
                and m.get_srcComponent() == 1
            ),
            timeout,
            keep=False,
        )
