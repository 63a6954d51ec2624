"""Real processes, a flying fleet: the operator bus and the mesh while the companions fly.

Four flights of the smallest containment fleet (``tests/conftest.py`` ``minimal_fleet``:
leaders L1 and L2, follower F1 between them; 50 Hz control, a 10 s mission) fly at the same
time, each as one ``sitl-bridge --lockstep`` plus one ``companion`` process per vehicle
(``sitl_bridge/fleet/sitl/``), a real Mosquitto broker per flight, real UDP on loopback:

- ``reference``: nothing happens to it; its telemetry is checked against the bridge's ground
  truth and its ``states.csv`` is what the next flight is compared with.
- ``quiet``: everything that must change nothing in flight, all at once: malformed operator
  commands (each gets an error ack), the broker SIGKILLed mid-flight and restarted (the
  companions reconnect, telemetry resumes, the retained status is ``online`` again), and
  forged, unsigned/truncated, replayed (captured real packets sent again), wrong-version,
  wrong-fleet, wrong-sender and random datagrams on the follower's mesh port (each counted by
  reason, in telemetry, in the exit log line and in the recorder's events).
- ``loss``: the follower's packets from L1 dropped in the kernel (nftables) for 1 s of
  mission time: F1 holds, then resumes (docs/mesh.md), read from its flight log's
  ``degradation`` column. (Its excursion meanwhile is measured and printed: the safety filter
  keeps running during the hold, docs/mesh.md "Degradation policy".)
- ``land``: an operator ``land`` to F1 only: acked, F1 lands and disarms (the bridge's ground
  truth says so), the leaders fly their mission on as in ``reference``.

50 Hz control rather than the paper's 100 Hz halves the work per simulated second: these
tests are about the processes, the bus and the mesh, not about control performance. The four
flights take 30-130 s of wall time together on a 2-core machine, depending on its load.

Why lockstep: it makes a flight a function of the fleet file alone (docs/lockstep.md), so
"changes nothing" can be tested as *the same ``states.csv`` row for row* rather than with a
tolerance, and the test is as meaningful on this loaded 2-core box as on an idle one (in real
time, deadline misses under load would make two identical flights differ anyway). Flight never
waits on the broker and a dropped datagram never reaches the law, so nothing in ``quiet`` may
show in the ground truth.

Ports: this file uses 36000-36399 only (other suites fly fleets on this machine at the same
time on other ranges). Flight ``s`` uses ``base = 36000 + 100 s``: vehicle ``k``'s companion
MAVLink ``base + k``, the bridge's endpoint ``base + 10 + k``, mesh ``base + 20 + k``, the
broker ``base + 90``. Dropping one leader's packets and capturing real packets need root
(nftables, an ``AF_PACKET`` socket on ``lo``); without it those checks are skipped.
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import json
import math
import os
import random
import re
import shutil
import socket
import struct
import subprocess
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import paho.mqtt.client as mqtt
import pytest

from companion.config import load_fleet_config
from companion.mesh.packet import PacketCodec, VehicleState
from companion.mesh.settings import parse_mesh_section
from companion.recorder import read_flight_log
from sitl_bridge.fleet.sitl import SitlRun
from sitl_bridge.toml_write import dumps
from tests.conftest import minimal_fleet
from tests.fixtures.flights import FixedPortBroker, flying
from tests.fixtures.mosquitto import find_mosquitto

pytestmark = pytest.mark.timeout(480)

PORTS = (36000, 36399)
RATE_HZ = 50.0
TICK_S = 1.0 / RATE_HZ
DURATION_S = 10.0
START_AT_S = 4.0
"""Bridge time of mission time 0 (``[link] start_at_s``): preflight takes about 1 s of
simulated time, arming up to 2 s (OFFBOARD, then armed, each confirmed from PX4's 1 Hz
heartbeat), so ``arm_lead_s`` is 2.5 s and every vehicle flies from mission time 0."""
ARM_LEAD_S = 2.5
FLIGHTS = ("reference", "quiet", "loss", "land")
WALL_BUDGET_S = 300.0
"""Per flight; a healthy one takes well under a minute even on a loaded machine."""
FLEET = "mini"
IDS = ("L1", "L2", "F1")

BLOCK_AT, UNBLOCK_AT = 3.0, 4.0
"""``loss``: mission times of the L1 -> F1 block and its end."""
LAND_AT = 5.0
"""``land``: mission time of the operator's land to F1 (converged by then)."""
BROKER_DOWN_AT, BROKER_UP_AT = 3.0, 5.0
"""``quiet``: mission times at which the broker is killed and started again."""
ATTACK_FROM, ATTACK_UNTIL = 1.0, 8.0
"""``quiet``: mission times between which F1's mesh port is under fire."""

MALFORMED: tuple[tuple[bytes, str], ...] = (
    (b'{"command": "land", ', "not JSON"),
    (b'{"command": "fly", "id": "bad-1"}', "command: unknown 'fly'"),
    (b'{"command": 5, "id": "bad-2"}', "command: expected a string"),
    (b'{"command": "formation", "formation": 3, "id": "bad-3"}', "formation: expected"),
    (b'{"command": "formation", "formation": "circle", "id": "bad-4"}', "formation: unknown"),
    (b'{"command": "land", "id": "bad-5", "speed": 2}', "unknown key 'speed'"),
    (b'{"command": "land", "id": true}', "id: expected"),
    (b'{"command": "start", "at_unix": "soon", "id": "bad-7"}', "at_unix: expected a number"),
    (b'["land"]', "expected a JSON object"),
    (b'{"command": "land", "command": "hold"}', "duplicate key"),
    (b"\xff\xfe land", "not UTF-8"),
    (b'{"command": "land", "id": "bad-11", "pad": "' + b"x" * 5000 + b'"}', "oversize"),
    (b'{"id": "bad-12"}', "command: missing"),
    (b'{"command": "land", "id": NaN}', "not JSON"),
)
"""Payloads for F1's command topic (several are almost a valid ``land``), and a piece of the
error each ack must carry."""


def ports(slot: int) -> dict[str, int]:
    base = PORTS[0] + 100 * slot
    assert base + 90 <= PORTS[1]
    return {"base": base, "bridge": base + 10, "mesh": base + 20, "broker": base + 90}


def write_fleet(directory: Path, slot: int, broker_port: int) -> Path:
    p = ports(slot)
    d = minimal_fleet()
    d["controller"]["rate_hz"] = RATE_HZ
    d["mission"]["duration_s"] = DURATION_S
    for k, v in enumerate(d["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{p['base'] + k}"
    d["mesh"] = {"host": "127.0.0.1", "base_port": p["mesh"]}
    d["sitl"] = {
        "bind_host": "127.0.0.1",
        "bind_base_port": p["bridge"],
        "gcs": False,
        # A companion that exits (F1 after its landing, the first one done at mission end)
        # holds the clock this long; a live one slower than this would be detached and the
        # flight would no longer repeat, so it is generous for a loaded machine.
        "lockstep_timeout_s": 5.0,
    }
    # Every companion hands its vehicle to Hold at mission end and exits within a heartbeat,
    # so no flight waits for landings it does not test.
    d["link"] = {"start_at_s": START_AT_S, "arm_lead_s": ARM_LEAD_S, "land_at_end": False}
    d["mqtt"] = {
        "url": f"mqtt://127.0.0.1:{broker_port}",
        "reconnect_min_s": 0.1,
        "reconnect_max_s": 0.5,
        "keepalive_s": 5,
        "telemetry_hz": 5.0,
    }
    path = directory / "fleet.toml"
    path.write_text(dumps(d, header=f"test_companion_flight, ports {p['base']}..{p['broker']}"))
    return path


# -- MQTT: an observer that records everything of the fleet ------------------------------------


@dataclass(frozen=True)
class Message:
    wall: float
    topic: str
    payload: bytes
    retain: bool

    def json(self) -> dict:
        return json.loads(self.payload)


class Observer:
    """A paho client (its own thread) recording every message under ``topic``; reconnects."""

    def __init__(self, port: int, topic: str, name: str) -> None:
        self.messages: list[Message] = []
        self.connects = 0
        self._cond = threading.Condition()
        self.topic = topic
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=name, clean_session=True)
        c.on_connect = self._on_connect
        c.on_message = self._on_message
        c.reconnect_delay_set(0.1, 0.5)
        c.connect_async("127.0.0.1", port, keepalive=5)
        c.loop_start()
        self.client = c

    def _on_connect(self, client, _userdata, _flags, reason_code, _properties) -> None:
        if not reason_code.is_failure:
            self.connects += 1
            client.subscribe(self.topic, qos=1)

    def _on_message(self, _client, _userdata, msg) -> None:
        with self._cond:
            self.messages.append(Message(time.time(), msg.topic, bytes(msg.payload), msg.retain))
            self._cond.notify_all()

    def publish(self, topic: str, payload: bytes) -> None:
        self.client.publish(topic, payload, qos=1).wait_for_publish(10)

    def wait(self, predicate: Callable[[Message], bool], timeout: float) -> Message | None:
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for m in self.messages[seen:]:
                    if predicate(m):
                        return m
                seen = len(self.messages)
                left = deadline - time.monotonic()
                if left <= 0 or ABORT.is_set():
                    return None
                self._cond.wait(min(left, 0.5))

    def on(self, topic: str) -> list[Message]:
        with self._cond:
            return [m for m in self.messages if m.topic == topic]

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.disconnect()
        self.client.loop_stop()


def topic(vid: str | None, kind: str) -> str:
    return f"quadfleet/{FLEET}/{kind}" if vid is None else f"quadfleet/{FLEET}/{vid}/{kind}"


# -- the kernel's help: dropping one leader's packets, capturing real ones ---------------------


def _root() -> bool:
    return os.geteuid() == 0


class NftDrop:
    """An nftables table of this process dropping UDP ``sport -> dport`` on loopback."""

    PREFIX = "qf_cftest_"

    def __init__(self) -> None:
        self.table = f"{self.PREFIX}{os.getpid()}"
        self.available = _root() and shutil.which("nft") is not None
        if self.available:
            self._remove_dead_owners()

    def _nft(self, *args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["nft", *args], input=stdin, text=True, capture_output=True, check=False
        )

    def _remove_dead_owners(self) -> None:
        for line in self._nft("list", "tables").stdout.splitlines():
            name = line.split()[-1]
            if (
                name.startswith(self.PREFIX)
                and not Path(f"/proc/{name[len(self.PREFIX) :]}").exists()
            ):
                self._nft("delete", "table", "inet", name)

    def drop(self, sport: int, dport: int) -> None:
        rules = (
            f"table inet {self.table} {{ chain input {{ type filter hook input priority -5; "
            f"policy accept; ip saddr 127.0.0.1 udp sport {sport} udp dport {dport} "
            "counter drop; }; }"
        )
        done = self._nft("-f", "-", stdin=rules)
        assert done.returncode == 0, done.stderr

    def dropped_packets(self) -> int:
        text = self._nft("list", "table", "inet", self.table).stdout
        found = re.search(r"counter packets (\d+)", text)
        return int(found.group(1)) if found else -1

    def clear(self) -> None:
        if self.available:
            self._nft("delete", "table", "inet", self.table)


def _bpf_udp_dports(dports: tuple[int, ...]) -> list[tuple[int, int, int, int]]:
    """Classic BPF: accept IPv4 UDP (unfragmented) to one of ``dports`` (Ethernet framing)."""
    n = len(dports)
    accept, drop = 8 + n, 9 + n
    prog = [
        (0x28, 0, 0, 12),  # ldh [12]            ethertype
        (0x15, 0, drop - 2, 0x0800),  # IPv4?
        (0x30, 0, 0, 23),  # ldb [23]            protocol
        (0x15, 0, drop - 4, 17),  # UDP?
        (0x28, 0, 0, 20),  # ldh [20]            fragment offset
        (0x45, drop - 6, 0, 0x1FFF),
        (0xB1, 0, 0, 14),  # ldxb 4*([14]&0xf)   IP header length
        (0x48, 0, 0, 16),  # ldh [x+16]          UDP destination port
    ]
    for i, port in enumerate(dports):
        pc = 8 + i
        prog.append((0x15, accept - pc - 1, 0 if i < n - 1 else drop - pc - 1, port))
    return [*prog, (0x06, 0, 0, 0x40000), (0x06, 0, 0, 0)]


class Sniffer(threading.Thread):
    """Real mesh datagrams as the kernel delivered them on ``lo`` (AF_PACKET, root only)."""

    def __init__(self, dports: tuple[int, ...], stop: threading.Event) -> None:
        super().__init__(daemon=True, name="mesh-sniffer")
        self.stop = stop
        self.packets: deque[tuple[float, int, int, bytes]] = deque(maxlen=4096)
        """(monotonic, source port, destination port, UDP payload)."""
        self.lock = threading.Lock()
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
        prog = _bpf_udp_dports(dports)
        self._filter = ctypes.create_string_buffer(b"".join(struct.pack("=HBBI", *i) for i in prog))
        fprog = struct.pack("HP", len(prog), ctypes.addressof(self._filter))
        self.sock.setsockopt(socket.SOL_SOCKET, 26, fprog)  # SO_ATTACH_FILTER
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.1)
        self.dports = set(dports)

    def run(self) -> None:
        with self.sock:
            while not self.stop.is_set():
                try:
                    frame, addr = self.sock.recvfrom(65535)
                except TimeoutError:
                    continue
                if addr[2] == socket.PACKET_OUTGOING or len(frame) < 42:
                    continue  # lo shows every frame twice: going out and coming in
                if struct.unpack_from("!H", frame, 12)[0] != 0x0800 or frame[23] != 17:
                    continue
                udp = 14 + 4 * (frame[14] & 0x0F)
                sport, dport, length = struct.unpack_from("!HHH", frame, udp)
                if dport in self.dports:
                    with self.lock:
                        self.packets.append(
                            (time.monotonic(), sport, dport, frame[udp + 8 : udp + length])
                        )

    def take(self, sports: set[int], dport: int, older_than: float | None = None) -> list[bytes]:
        """Captured payloads ``sports -> dport`` (removed), optionally only those older than
        ``older_than`` wall seconds."""
        now = time.monotonic()
        keep, out = deque(maxlen=self.packets.maxlen), []
        with self.lock:
            for item in self.packets:
                mono, sport, dp, data = item
                if (
                    sport in sports
                    and dp == dport
                    and (older_than is None or now - mono >= older_than)
                ):
                    out.append(data)
                else:
                    keep.append(item)
            self.packets = keep
        return out


# -- one flight --------------------------------------------------------------------------------

ABORT = threading.Event()
"""Set by the fixture's teardown: every script thread gives up its waits."""


@dataclass
class Flight:
    name: str
    slot: int
    out: Path
    config: Path
    broker: FixedPortBroker
    observer: Observer
    run: SitlRun | None = None
    error: BaseException | None = None
    script_error: BaseException | None = None
    notes: dict = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)

    @property
    def truth_path(self) -> Path:
        return self.out / "bridge" / "states.csv"

    def mission_time(self) -> float:
        """Newest mission time known: the bridge's ground truth (flushed every second) or the
        freshest telemetry."""
        t = _last_truth_time(self.truth_path) - START_AT_S
        for m in reversed(self.observer.messages[-20:]):
            if m.topic.endswith("/telemetry"):
                with contextlib.suppress(ValueError, KeyError):
                    t = max(t, float(m.json()["t"]))
                break
        return t

    def wait_mission(self, t: float, timeout: float = WALL_BUDGET_S) -> float:
        deadline = time.monotonic() + timeout
        while (now := self.mission_time()) < t:
            if ABORT.is_set() or self.done.is_set() or time.monotonic() > deadline:
                raise RuntimeError(f"{self.name}: mission time {t} not reached (at {now:.2f})")
            time.sleep(0.02)
        return now

    def check(self) -> None:
        """The flight itself went well (else every test of it says why)."""
        if self.error is not None:
            raise AssertionError(f"{self.name}: harness failed: {self.error!r}")
        if self.script_error is not None:
            raise AssertionError(f"{self.name}: script failed: {self.script_error!r}")
        assert self.run is not None and not self.run.failures, (self.name, self.run.failures)

    # -- what the flight left behind

    def truth_lines(self) -> list[str]:
        return self.truth_path.read_text().splitlines()

    def truth(self) -> dict[str, dict[str, np.ndarray]]:
        """Ground truth per vehicle: column -> array (numbers where they parse)."""
        with self.truth_path.open() as fh:
            rows = list(csv.DictReader(fh))
        out: dict[str, dict[str, np.ndarray]] = {}
        for vid in IDS:
            mine = [r for r in rows if r["vehicle"] == vid]
            cols = {}
            for key in mine[0]:
                try:
                    cols[key] = np.array([float(r[key]) for r in mine])
                except ValueError:
                    cols[key] = np.array([r[key] for r in mine])
            out[vid] = cols
        return out

    def flight_log(self, vid: str) -> tuple[list[str], list[list[str]]]:
        d = self.out / "logs" / vid
        logs = sorted(p for p in d.glob(f"{vid}-*.csv") if not p.name.endswith(".events.csv"))
        return read_flight_log(logs[-1])

    def events(self, vid: str) -> list[dict[str, str]]:
        path = next((self.out / "logs" / vid).glob(f"{vid}-*.events.csv"))
        with path.open() as fh:
            return list(csv.DictReader(fh))

    def log_text(self, vid: str) -> str:
        return (self.out / "logs" / f"{vid}.log").read_text(errors="replace")

    def telemetry(self, vid: str) -> list[dict]:
        return [m.json() for m in self.observer.on(topic(vid, "telemetry"))]

    def acks(self, vid: str) -> list[dict]:
        return [m.json() for m in self.observer.on(topic(vid, "ack"))]


def _last_truth_time(path: Path) -> float:
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 4096))
            lines = fh.read().decode(errors="replace").splitlines()[:-1]
    except OSError:
        return -1e9
    for line in reversed(lines):
        with contextlib.suppress(ValueError):
            return float(line.split(",", 1)[0])
    return -1e9


# -- the scripts: what happens to each flight while it flies -----------------------------------


def script_reference(f: Flight, _ctx: dict) -> None:
    del f


def script_quiet(f: Flight, ctx: dict) -> None:
    cfg = load_fleet_config(f.config)
    attack = MeshAttack(cfg, f, ctx.get("sniff", False))
    f.notes["attack"] = attack
    f.wait_mission(ATTACK_FROM)
    attack.start()
    try:
        f.wait_mission(2.0)
        for payload, _ in MALFORMED:
            f.observer.publish(topic("F1", "command"), payload)
        got = f.observer.wait(
            lambda m: len(f.observer.on(topic("F1", "ack"))) >= len(MALFORMED), 30
        )
        f.notes["malformed_acked"] = got is not None
        f.observer.publish(topic(None, "command"), b'{"command": "hover", "id": "fleet-bad"}')
        f.observer.wait(lambda m: sum(len(f.acks(v)) for v in IDS) >= len(MALFORMED) + 3, 30)

        f.notes["broker_down_t"] = f.wait_mission(BROKER_DOWN_AT)
        f.notes["broker_down_wall"] = time.time()
        f.broker.stop(kill=True)
        f.notes["broker_up_t"] = f.wait_mission(BROKER_UP_AT)
        f.broker.start()
        up = f.notes["broker_up_wall"] = time.time()

        # Telemetry resumes and every status is "online" again; then a new subscriber must be
        # handed that status as a retained message.
        resumed = {}
        for vid in IDS:
            m = f.observer.wait(
                lambda m, vid=vid: m.topic == topic(vid, "telemetry") and m.wall > up, 30
            )
            resumed[vid] = None if m is None else m.wall - up
        f.notes["telemetry_resumed_after_s"] = resumed
        for vid in IDS:
            f.observer.wait(
                lambda m, vid=vid: (
                    m.topic == topic(vid, "status")
                    and m.wall > up
                    and m.json().get("status") == "online"
                ),
                30,
            )
        fresh = Observer(f.broker.port, topic("+", "status"), f"{f.name}-fresh-{os.getpid()}")
        try:
            retained = {}
            for vid in IDS:
                m = fresh.wait(lambda m, vid=vid: m.topic == topic(vid, "status") and m.retain, 15)
                retained[vid] = None if m is None else m.json()
            f.notes["retained_after_restart"] = retained
        finally:
            fresh.close()
        f.wait_mission(ATTACK_UNTIL)
    finally:
        attack.stop.set()
        attack.join(10)


def script_loss(f: Flight, ctx: dict) -> None:
    nft: NftDrop = ctx["nft"]
    cfg = load_fleet_config(f.config)
    l1, f1 = cfg.vehicle("L1").mesh_address[1], cfg.vehicle("F1").mesh_address[1]
    if nft.available:
        f.notes["block_t"] = f.wait_mission(BLOCK_AT)
        nft.drop(l1, f1)
        f.notes["unblock_t"] = f.wait_mission(UNBLOCK_AT)
        f.notes["nft_dropped"] = nft.dropped_packets()
        nft.clear()


def script_land(f: Flight, _ctx: dict) -> None:
    f.notes["land_t"] = f.wait_mission(LAND_AT)
    f.notes["land_wall"] = time.time()
    land = {"command": "land", "id": "op-land-F1", "sent_unix": time.time()}
    f.observer.publish(topic("F1", "command"), json.dumps(land).encode())
    ack = f.observer.wait(lambda m: m.topic == topic("F1", "ack"), 30)
    f.notes["land_ack_after_s"] = None if ack is None else ack.wall - f.notes["land_wall"]


SCRIPTS = {
    "reference": script_reference,
    "quiet": script_quiet,
    "loss": script_loss,
    "land": script_land,
}


KERNEL_SHED = ("size", "magic", "version", "fleet")
"""Drop reasons of datagrams the mesh socket's filter sheds before the companion reads them."""


class MeshAttack(threading.Thread):
    """Everything a receiver must drop, aimed at F1's mesh port while the fleet flies.

    Every round: a forged packet (another key), one with a zeroed tag, an unsigned one (the 84
    bytes without the tag), a truncated and a padded one, wrong version, kind, fleet and sender
    index, F1's own packet sent back to it, 100 random bytes and a random-length datagram; and
    every real packet captured on ``lo`` 0.3 s earlier, sent again (a replay). At the end the
    first captured packets are replayed once more (far below the window by then). ``sent``
    counts each kind by the drop reason it must produce.
    """

    def __init__(self, cfg, f: Flight, sniff: bool) -> None:
        super().__init__(daemon=True, name="mesh-attack")
        self.stop = threading.Event()
        self.sent: Counter[str] = Counter()
        self.replayed = 0
        self.target = cfg.vehicle("F1").mesh_address
        self.leaders = {cfg.vehicle(v).mesh_address[1] for v in ("L1", "L2")}
        self.l1 = cfg.vehicle("L1").mesh_address[1]
        self.settings = parse_mesh_section(cfg)
        self.codec = PacketCodec(self.settings.key, cfg.fleet.name, len(cfg.vehicles))
        self.forger = PacketCodec(bytes(range(32)), cfg.fleet.name, len(cfg.vehicles))
        self.rng = random.Random(7)
        self.sniffer = Sniffer((self.target[1], self.l1), self.stop) if sniff else None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:
            self.error = exc

    def _run(self) -> None:
        if self.sniffer is not None:
            self.sniffer.start()
        first: list[bytes] = []
        real = self._synthetic(0)
        own = self._synthetic(2)
        seq = 1 << 62
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:

            def send(data: bytes, reason: str) -> None:
                sock.sendto(data, self.target)
                self.sent[reason] += 1

            while not self.stop.wait(0.025):
                if self.sniffer is not None:
                    captured = self.sniffer.take(self.leaders, self.target[1], older_than=0.3)
                    mine = self.sniffer.take({self.target[1]}, self.l1)
                    if captured:
                        real = captured[-1]
                        if len(first) < 16:
                            first += captured[: 16 - len(first)]
                    if mine:
                        own = mine[-1]
                        send(own, "own")
                    for data in captured:
                        send(data, "replayed")
                seq += 1
                state = VehicleState(0.0, (0.0, 0.0, 1.0), (0.0,) * 3, 0.0, 0.0, (0.0,) * 4)
                send(self.forger.encode(0, seq, time.time_ns(), state), "tag")
                send(real[:84] + bytes(16), "tag")
                send(real[:84], "size")
                send(real[: self.rng.randrange(1, 99)], "size")
                send(real + b"\x00", "size")
                send(real[:2] + b"\x02" + real[3:], "version")
                send(real[:3] + b"\x09" + real[4:], "kind")
                send(real[:4] + bytes(b ^ 0xFF for b in real[4:8]) + real[8:], "fleet")
                send(real[:8] + struct.pack("!H", 7) + real[10:], "sender")
                noise = b"X" + self.rng.randbytes(99)
                send(noise, "magic")
                n = self.rng.choice([0, 1, 16, 99, 101, 200, 1400])
                send(self.rng.randbytes(n), "size")
            for data in first:
                send(data, "replayed")
        if self.sniffer is not None:
            self.sniffer.join(5)

    def _synthetic(self, sender: int) -> bytes:
        """A correctly signed packet (used until real ones are captured; never accepted: its
        mission time is far in the past and F1 never sends as another vehicle)."""
        state = VehicleState(-1e6, (0.0, 0.0, 1.0), (0.0,) * 3, 0.0, 0.0, (0.0,) * 4)
        return self.codec.encode(sender, 1, time.time_ns(), state)


# -- the fixture -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> Iterator[dict[str, Flight]]:
    find_mosquitto()
    root = tmp_path_factory.mktemp("companion_flight")
    ABORT.clear()
    nft = NftDrop()
    ctx = {"nft": nft, "sniff": _root()}
    out: dict[str, Flight] = {}
    started = time.monotonic()
    with contextlib.ExitStack() as stack:
        stack.callback(nft.clear)
        for slot, name in enumerate(FLIGHTS):
            p = ports(slot)
            d = root / name
            d.mkdir()
            broker = stack.enter_context(FixedPortBroker(d, p["broker"]))
            observer = Observer(
                p["broker"], f"quadfleet/{FLEET}/#", f"{name}-observer-{os.getpid()}"
            )
            stack.callback(observer.close)
            out[name] = Flight(name, slot, d, write_fleet(d, slot, p["broker"]), broker, observer)

        script = lambda f: SCRIPTS[f.name](f, ctx)  # noqa: E731
        stack.enter_context(flying(out, script, ABORT, WALL_BUDGET_S))
        print(f"\n{len(out)} flights in {time.monotonic() - started:.1f} s of wall time")
        for f in out.values():
            if f.run is not None:
                print(f"  {f.name}: harness {f.run.wall_s:.1f} s, {f.notes}")
        yield out


# -- 1. the operator bus ----------------------------------------------------------------------


def _nearest(truth: dict[str, np.ndarray], bridge_t: float) -> int:
    return int(np.argmin(np.abs(truth["t"] - bridge_t)))


def test_telemetry_while_flying_matches_the_ground_truth(flights):
    f = flights["reference"]
    f.check()
    truth = f.truth()
    for vid in IDS:
        msgs = f.telemetry(vid)
        # The mission's messages (the law still runs for the heartbeat that confirms Hold at
        # the end, while the first companion done is already gone from the others' mesh; at
        # mission time 0 the phase may be newer than the last tick, which did not fly yet).
        flying = [m for m in msgs if m["mode"] == "flying" and TICK_S < m["t"] < DURATION_S]
        assert len(flying) >= 10, (vid, len(msgs), f.log_text(vid)[-2000:])
        seqs = [m["seq"] for m in msgs]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        worst = 0.0
        for m in flying:
            assert m["vehicle"] == vid and m["fleet"] == FLEET
            row = _nearest(truth[vid], m["t"] + START_AT_S)
            bridge = np.array([truth[vid][k][row] for k in ("x", "y", "z")])
            # Telemetry's t is the newest state's; its position the last tick's: one tick apart.
            worst = max(worst, float(np.linalg.norm(np.array(m["position"]) - bridge)))
            assert len(m["gains"]) == 4 and all(g is not None and g >= 0 for g in m["gains"])
            assert len(m["error"]) == 4 and all(math.isfinite(e) for e in m["error"])
            assert len(m["desired"]) == 4 and len(m["sigma"]) == 4 and len(m["command"]) == 4
            assert m["errors"] == [], m["errors"]
            assert m["link"]["armed"] is True and m["link"]["autopilot_mode"] == "OFFBOARD"
            assert m["mesh"]["lost"] == [] and m["mesh"]["dropped"] == {}
        assert worst < 0.05, (vid, worst)
        print(
            f"{vid}: {len(msgs)} telemetry messages, {len(flying)} flying, "
            f"|p - truth| <= {worst:.4f} m"
        )
    late = [m for m in f.telemetry("F1") if m["mode"] == "flying" and m["t"] > DURATION_S - 2.0]
    assert late and all(m["degradation"] == "nominal" for m in late)
    assert max(np.linalg.norm(m["error"][:3]) for m in late) < 0.05
    status = [m.json() for m in f.observer.on(topic("F1", "status"))]
    assert status[0]["status"] == "online", status[0]
    assert status[-1]["status"] == "offline" and status[-1]["clean"] is True, status[-1]


def test_malformed_commands_get_error_acks_and_change_nothing(flights):
    f, ref = flights["quiet"], flights["reference"]
    f.check()
    acks = f.acks("F1")
    assert len(acks) == len(MALFORMED) + 1, acks
    for (payload, expected), ack in zip(MALFORMED, acks, strict=False):
        assert ack["ok"] is False and ack["vehicle"] == "F1", (payload[:60], ack)
        assert expected in ack["error"], (payload[:60], ack)
    assert acks[1]["id"] == "bad-1" and acks[1]["command"] == "fly"
    for vid in IDS:
        fleet_ack = f.acks(vid)[-1]
        assert fleet_ack["id"] == "fleet-bad" and not fleet_ack["ok"], fleet_ack
        assert "operator:" not in f.log_text(vid)  # nothing reached a state machine
    assert_same_flight(f, ref)


def assert_same_flight(f: Flight, ref: Flight) -> None:
    """Row for row the same ground truth until mission end (then the bridge runs free)."""
    end = START_AT_S + DURATION_S - TICK_S

    def rows(flight: Flight) -> list[str]:
        return [r for r in flight.truth_lines()[1:] if float(r.split(",", 1)[0]) <= end + 1e-9]

    mine, theirs = rows(f), rows(ref)
    assert len(mine) == len(theirs) == 3 * (round(end / TICK_S) + 1), (len(mine), len(theirs))
    for a, b in zip(mine, theirs, strict=True):
        assert a == b, f"{f.name} differs from {ref.name} first at\n  {a}\n  {b}"


def test_broker_killed_and_restarted_mid_flight_changes_nothing(flights):
    f, ref = flights["quiet"], flights["reference"]
    f.check()
    n = f.notes
    assert BROKER_DOWN_AT <= n["broker_down_t"] < n["broker_up_t"] < DURATION_S - 1.0, n
    assert_same_flight(f, ref)
    for vid in IDS:
        assert n["telemetry_resumed_after_s"][vid] is not None, (vid, n)
        status = n["retained_after_restart"][vid]
        assert status is not None and status["status"] == "online", (vid, status)
        connected = f.log_text(vid).count("mqtt: connected")
        assert connected >= 2, (vid, f.log_text(vid)[-2000:])
        up = [m for m in f.telemetry(vid) if m["wall_time"] > n["broker_up_wall"]]
        assert up and max(m["t"] for m in up) > n["broker_up_t"]
    print(
        f"broker down at t = {n['broker_down_t']:.2f} s, up at {n['broker_up_t']:.2f} s; "
        f"telemetry back after {n['telemetry_resumed_after_s']} s of wall time"
    )


def test_land_command_lands_one_vehicle_the_others_fly_on(flights):
    f, ref = flights["land"], flights["reference"]
    f.check()
    ack = f.acks("F1")[-1]
    assert ack == {
        "vehicle": "F1",
        "id": "op-land-F1",
        "command": "land",
        "ok": True,
        "error": None,
    }
    truth, base = f.truth(), ref.truth()
    land_t = f.notes["land_t"] + START_AT_S
    f1 = truth["F1"]
    after = f1["t"] > land_t
    assert (f1["mode"][after] == "LAND").any()
    # After the auto-disarm PX4 shows the last user mode that allows arming again (OFFBOARD).
    assert f1["landed"][-1] == 1 and f1["armed"][-1] == 0 and f1["z"][-1] < 0.05
    touchdown = f1["t"][after & (f1["landed"] == 1)][0]
    disarmed = f1["t"][after & (f1["armed"] == 0)][0]
    assert touchdown <= disarmed
    phases = [e["detail"] for e in f.events("F1") if e["kind"] == "phase"]
    assert "landing: operator" in phases and phases[-1] == "done: landed and disarmed", phases
    mission_end = START_AT_S + DURATION_S - TICK_S
    worst = 0.0
    for vid in ("L1", "L2"):
        mine, theirs = truth[vid], base[vid]
        window = (mine["t"] >= land_t) & (mine["t"] <= mission_end)
        assert window.sum() > 50
        assert (mine["mode"][window] == "OFFBOARD").all() and (mine["armed"][window] == 1).all()
        assert np.all(np.abs(mine["z"][window] - 1.0) < 0.1)
        k = np.searchsorted(theirs["t"], mine["t"][window])
        d = np.hypot(mine["x"][window] - theirs["x"][k], mine["y"][window] - theirs["y"][k])
        d = np.hypot(d, mine["z"][window] - theirs["z"][k])
        worst = max(worst, float(d.max()))
    assert worst < 0.05, worst
    print(
        f"land sent at t = {f.notes['land_t']:.2f} s (acked after "
        f"{f.notes['land_ack_after_s']:.2f} s wall); F1 touched down at "
        f"{touchdown - START_AT_S:.2f} s, disarmed at "
        f"{disarmed - START_AT_S:.2f} s; leaders within {worst * 1000:.1f} mm of the reference"
    )


# -- 2. the mesh under fire -------------------------------------------------------------------


def test_mesh_attack_is_dropped_counted_and_visible(flights):
    f, ref = flights["quiet"], flights["reference"]
    f.check()
    attack: MeshAttack = f.notes["attack"]
    assert attack.error is None, attack.error
    sent = dict(attack.sent)
    replayed = sent.pop("replayed", 0)
    final = f.telemetry("F1")[-1]["mesh"]["dropped"]
    # The exit line and the recorder's event are the same count (after the last telemetry).
    line = re.search(r"mesh at exit: (.*)", f.log_text("F1"))
    assert line, f.log_text("F1")[-2000:]
    summary = [e["detail"] for e in f.events("F1") if e["kind"] == "mesh_summary"]
    assert summary == [line.group(1)]
    listed = re.search(r"\(([^)]*)\)", line.group(1)).group(1)
    counts = {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", listed)}
    kernel = re.search(r"kernel dropped (\d+)", line.group(1))
    print(f"sent to F1: {sent}, replayed {replayed}; F1 dropped at exit: {counts}, {kernel}")
    # The wrong size, magic, version or fleet never reach the companion: its socket filter
    # sheds them in the kernel (companion/mesh/kernel_filter.py), which counts them.
    shed = sum(sent.pop(reason, 0) for reason in KERNEL_SHED)
    assert kernel and int(kernel.group(1)) == shed, (line.group(1), shed)
    assert not set(counts) & set(KERNEL_SHED), counts
    for reason, n in sent.items():
        assert counts.get(reason) == n, (reason, n, counts)
        assert final.get(reason, 0) <= n
    assert sum(counts.get(r, 0) for r in ("replay", "window", "stale")) == replayed
    assert set(counts) <= set(sent) | {"replay", "window", "stale"}
    assert ref.telemetry("F1")[-1]["mesh"]["dropped"] == {}
    assert "dropped 0" in re.search(r"mesh at exit: (.*)", ref.log_text("F1")).group(1)
    # ... and the follower flew exactly as without the attack, into its containment point.
    assert_same_flight(f, ref)
    truth = f.truth()
    end = np.searchsorted(truth["F1"]["t"], START_AT_S + DURATION_S - TICK_S)
    point = 0.5 * sum(np.array([truth[v][k][end] for k in "xyz"]) for v in ("L1", "L2"))
    miss = float(np.linalg.norm(np.array([truth["F1"][k][end] for k in "xyz"]) - point))
    assert miss < 0.05, miss
    print(f"F1 {miss * 1000:.1f} mm from its containment point at mission end")


def test_replayed_real_packets_are_refused(flights):
    f = flights["quiet"]
    f.check()
    if f.notes["attack"].sniffer is None:
        pytest.skip("capturing real packets needs root (AF_PACKET)")
    attack = f.notes["attack"]
    assert attack.sent["replayed"] > 100 and attack.sent["own"] > 50, attack.sent


# -- 3. a neighbour lost and back -------------------------------------------------------------


def test_follower_holds_while_a_leader_is_silent_then_resumes(flights):
    f = flights["loss"]
    f.check()
    if "block_t" not in f.notes:
        pytest.skip("dropping a leader's packets needs root and nft")
    assert f.notes["nft_dropped"] > 10, f.notes
    header, rows = f.flight_log("F1")
    col = {name: k for k, name in enumerate(header)}
    flying = [r for r in rows if r[col["mode"]] == "flying"]
    t = np.array([float(r[col["t"]]) for r in flying])
    age = np.array([float(r[col["age_L1"]]) for r in flying])
    deg = [r[col["degradation"]] for r in flying]
    desired = np.array([[float(r[col[k]]) for k in ("xd", "yd", "zd")] for r in flying])
    runs = [deg[0]]
    for d in deg[1:]:
        if d != runs[-1]:
            runs.append(d)
    assert runs == ["nominal", "hold", "nominal"], runs
    hold = np.array([d == "hold" for d in deg])
    first, last = np.flatnonzero(hold)[[0, -1]]
    silent_from = t[first - 1] - age[first - 1]  # stamp of L1's last state before the block
    # L1's state came back where its age falls again (below one tick) after the hold began.
    recovered = first + int(np.flatnonzero(age[first:] <= TICK_S + 1e-6)[0])
    back_at = t[recovered]
    timeout, resume = 0.5, 0.5  # docs/mesh.md defaults: timeout_s, resume_after_s
    assert abs((t[first] - silent_from) - timeout) <= 2 * TICK_S + 1e-6, (t[first], silent_from)
    assert abs((t[last + 1] - back_at) - resume) <= 2 * TICK_S + 1e-6, (t[last + 1], back_at)
    # Holding means holding the last safe desired state, not following a stale leader.
    assert np.ptp(desired[first : last + 1], axis=0).max() < 1e-9
    events = [(e["kind"], e["detail"]) for e in f.events("F1")]
    assert ("mesh_lost", "L1") in events and ("mesh_recovered", "L1") in events
    held = [m for m in f.telemetry("F1") if m.get("degradation") == "hold"]
    assert held and any("mesh: L1 lost" in e for m in held for e in m["errors"]), held[:2]
    # Measured, not asserted: the safety filter still runs while F1 holds, and an ageing
    # neighbour state 1 m away is soon a barrier no admissible command meets (docs/mesh.md).
    truth = f.truth()
    tt = truth["F1"]["t"] - START_AT_S
    xyz = {v: np.stack([truth[v][k] for k in "xyz"], axis=1) for v in IDS}
    miss = np.linalg.norm(xyz["F1"] - 0.5 * (xyz["L1"] + xyz["L2"]), axis=1)
    during = (tt >= silent_from) & (tt <= DURATION_S)
    worst = int(np.argmax(np.where(during, miss, -1.0)))
    lowest = min(xyz[v][during, 2].min() for v in ("L1", "L2"))
    outage = [r for r in flying if float(r[col["t"]]) >= silent_from]
    ages = {
        kind: next((float(r[col["age_L1"]]) for r in outage if float(r[col[kind]])), math.nan)
        for kind in ("safety_intervened", "safety_fallback")
    }
    back = tt[(tt > t[last]) & during & (miss < 0.1)]
    print(
        f"L1 silent from t = {silent_from:.2f} s ({f.notes['nft_dropped']} packets dropped by "
        f"nft), F1 held {t[first]:.2f}-{t[last]:.2f} s, L1 back at {back_at:.2f} s, F1 nominal "
        f"again at {t[last + 1]:.2f} s; F1 up to {miss[worst]:.2f} m from its containment "
        f"point (t = {tt[worst]:.2f} s, z = {xyz['F1'][worst, 2]:.2f} m), back within 0.1 m "
        + (f"at t = {back[0]:.2f} s" if back.size else "not before the end")
        + f"; the filter intervened at L1 age {ages['safety_intervened']:.2f} s, fell back "
        f"at {ages['safety_fallback']:.2f} s; leaders' lowest z meanwhile {lowest:.2f} m"
    )
