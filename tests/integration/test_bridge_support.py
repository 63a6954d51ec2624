"""Shared pieces of the bridge's process tests: small fleet files, a bridge fixture, free ports.

Every test runs real ``sitl-bridge`` processes on real UDP ports. Ports are picked free by the
OS (other test suites run on this machine at the same time); the one test that uses PX4's
default ports takes a file lock and waits for them. The fixture stops every bridge it started,
also when the test fails.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from sitl_bridge.bridge.harness import BridgeProcess
from tests.conftest import REPO
from tests.fixtures.mavclient import MavClient


def free_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports free right now (held together while picking)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


@dataclass(frozen=True)
class Fleet:
    """A fleet file written for one test, with the ports its vehicles use."""

    path: Path
    ids: tuple[str, ...]
    companion_ports: tuple[int, ...]
    bridge_ports: tuple[int, ...]

    def client(self, k: int = 0, **kw) -> MavClient:
        """A client on vehicle k's companion port, talking to its bridge port."""
        return MavClient(("127.0.0.1", self.bridge_ports[k]), self.companion_ports[k], **kw)


def write_fleet(
    tmp_path: Path,
    n: int = 1,
    sitl: dict | None = None,
    params: dict | None = None,
    rate_hz: float = 50.0,
    ports: tuple[list[int], list[int]] | None = None,
    name: str = "fleet.toml",
    default_ports: bool = False,
) -> Fleet:
    """n leaders 3 m apart on the ground; companion and bridge ports free (or as given).

    ``default_ports``: no overrides at all, PX4 SITL's 14540+k / 14580+k.
    """
    if default_ports:
        companion, bridge = [14540 + k for k in range(n)], [14580 + k for k in range(n)]
    else:
        companion, bridge = ports if ports else (free_ports(n), free_ports(n))
    ids = tuple(f"L{k + 1}" for k in range(n))
    lines = [
        "[fleet]",
        'name = "bridge-test"',
        "safety_distance_m = 0.3",
        "[controller]",
        f"rate_hz = {rate_hz}",
        "[mission]",
        "duration_s = 600.0",
        "[[mission.formations]]",
        'name = "solo"',
        "start_s = 0.0",
        "offsets = { " + ", ".join(f"{i} = [0.0, 0.0, 0.0]" for i in ids) + " }",
    ]
    for k, vid in enumerate(ids):
        lines += [
            "[[vehicles]]",
            f'id = "{vid}"',
            'role = "leader"',
            f"initial = [{3.0 * k}, 0.0, 0.0, 0.0]",
        ]
        if not default_ports:
            lines.append(f'mavlink = "udpin:0.0.0.0:{companion[k]}"')
    lines.append("[sitl]")
    for key, value in (sitl or {}).items():
        lines.append(f"{key} = {_toml_value(value)}")
    if params:
        lines.append("[sitl.params]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in params.items()]
    for k, vid in enumerate(ids if not default_ports else ()):
        lines += [f"[sitl.endpoints.{vid}]", f'bind = "127.0.0.1:{bridge[k]}"']
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Fleet(path, ids, tuple(companion), tuple(bridge))


@pytest.fixture
def bridges():
    """``start(fleet, *args)`` → a ready BridgeProcess; all are stopped after the test."""
    started: list[BridgeProcess] = []

    def start(fleet: Fleet | Path, *args: str, timeout: float = 180.0) -> BridgeProcess:
        path = fleet.path if isinstance(fleet, Fleet) else fleet
        proc = BridgeProcess(["--config", str(path), *args], cwd=REPO)
        started.append(proc)
        return proc.start(timeout)

    yield start
    for proc in started:
        proc.close()


@contextlib.contextmanager
def default_px4_ports(ports=(14540, 14580), wait_s: float = 120.0):
    """Hold a machine-wide lock on PX4's default SITL ports and wait until they are free."""
    lock = open("/tmp/quadfleet-px4-default-ports.lock", "w")  # noqa: SIM115
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                for port in ports:
                    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                        s.bind(("0.0.0.0", port))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"PX4's default ports {ports} stayed busy") from None
                time.sleep(0.5)
        yield
    finally:
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()


def wait_until(predicate, timeout: float, step: float = 0.05):
    """Poll ``predicate`` until it returns something truthy; that value, or None on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return None


def wait_standby(client: MavClient, sysid: int, timeout: float = 15.0) -> bool:
    """Until the autopilot's HEARTBEAT says STANDBY (booted, disarmed, ready to arm)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        hb = client.heartbeat_state(sysid, 1.5)
        if hb is not None and hb.system_status == 3:  # MAV_STATE_STANDBY
            return True
    return False


def test_free_ports_are_distinct_and_bindable():
    ports = free_ports(8)
    assert len(set(ports)) == 8
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports[0]))


def test_written_fleet_is_valid(tmp_path):
    from companion.config import load_fleet_config
    from sitl_bridge.config import load_simulation_config

    fleet = write_fleet(tmp_path, n=2, sitl={"gcs": False}, params={"COM_OBL_RC_ACT": 5})
    config = load_fleet_config(fleet.path)
    sim = load_simulation_config(config)
    assert config.ids == fleet.ids and sim.sitl.params == {"COM_OBL_RC_ACT": 5.0}
    assert sim.sitl.endpoints["L2"].bind == ("127.0.0.1", fleet.bridge_ports[1])


class LockstepCompanion:
    """Stands in for a companion in lockstep (docs/lockstep.md): attach, answer each tick.

    ``script(t_ms, client)`` runs before each answer (send commands there) and returns the
    answer's setpoint values (11 floats, NED, NaN = ignored); default: zero acceleration.
    """

    ACCEL_ONLY = 3135

    def __init__(self, fleet: Fleet, k: int = 0, script=None, mask: int = ACCEL_ONLY):
        self.sysid = k + 1
        self.client = fleet.client(k, sysid=self.sysid, compid=191)
        self.script = script
        self.mask = mask
        self.last_ms = -1
        self.answered = 0

    def attach(self) -> None:
        self.client.heartbeat(18)  # MAV_TYPE_ONBOARD_CONTROLLER

    def next_tick(self, timeout: float = 10.0):
        """The next LOCAL_POSITION_NED newer than the last answered one (None on timeout)."""
        return self.client.wait_for(
            lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > self.last_ms,
            timeout,
            keep=False,
        )

    def answer(self, tick) -> None:
        t_ms = tick.time_boot_ms
        values = self.script(t_ms, self.client) if self.script else None
        if values is None:
            values = (math.nan,) * 6 + (0.0, 0.0, 0.0, math.nan, math.nan)
        self.client.setpoint(self.sysid, self.mask, values, time_boot_ms=t_ms)
        self.last_ms = t_ms
        self.answered += 1

    def run(self, until_ms: int, timeout: float = 10.0) -> int:
        """Answer every tick up to ``until_ms``; returns the last tick answered."""
        while self.last_ms < until_ms:
            tick = self.next_tick(timeout)
            if tick is None:
                raise AssertionError(f"no lockstep tick after t={self.last_ms} ms")
            self.answer(tick)
        return self.last_ms
