"""Operator commands against a flying fleet: a flood, replays, stale and unsigned commands,
a start after the mission completed, and ``fleet command`` from the command line.

Two flights of the smallest containment fleet (``minimal_fleet``: L1, L2, F1; 50 Hz, a 12 s
mission, every vehicle landing at its end) fly at the same time, each one ``sitl-bridge
--lockstep`` plus one ``companion`` per vehicle (``sitl_bridge/fleet/sitl/``) and a real
Mosquitto. Commands must be stamped and HMAC-signed (``[mqtt] command_auth = "hmac"``):

- ``flood``: at mission time 2 s, 1,000 signed commands to F1, hold and start alternating
  (the last one a start), as fast as the broker takes them. Then a replay of the last one,
  a stale, a future, an unsigned and a forged command (all ``hold``: accepted, any one would
  stop F1). Once the mission's end has started F1's landing, a signed ``start``.
- ``cli``: ``fleet command FLEET land --vehicle F1`` at mission time 5 s; later, with F1's
  companion gone, ``fleet command ... hold --vehicle F1`` must exit non-zero.

Lockstep (docs/lockstep.md) makes the flights independent of this loaded machine's speed;
wall-clock figures (how soon after the flood everything was acked) are printed, and the one
asserted (nothing queued 1 s after the flood) has a large margin over the measured value.

Ports: 37000-37199 only. Flight ``s`` uses ``base = 37000 + 100 s``: companion MAVLink
``base + k``, the bridge ``base + 10 + k``, mesh ``base + 20 + k``, the broker ``base + 90``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

from companion.bus.signing import build_command
from sitl_bridge.fleet.sitl import SitlRun
from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet
from tests.fixtures.flights import FixedPortBroker, flying
from tests.fixtures.mosquitto import find_mosquitto

pytestmark = pytest.mark.timeout(1200)

PORTS = (37000, 37199)
FLEET = "mini"
KEY = bytes.fromhex("5a" * 32)
DURATION_S = 12.0
FLOOD_AT, FLOOD_N = 2.0, 1000
CLI_LAND_AT = 5.0
WALL_BUDGET_S = 600.0
"""Per flight; the bridge alone took 150 s to start on this box at load 17."""
ABORT = threading.Event()


def topic(vid: str | None, kind: str) -> str:
    return f"quadfleet/{FLEET}/{kind}" if vid is None else f"quadfleet/{FLEET}/{vid}/{kind}"


def signed(kind: str, cid: str, vid: str = "F1", *, sent=None, key=KEY, life=None) -> bytes:
    sent = time.time() if sent is None else sent
    t = topic(vid, "command")
    return build_command(kind, topic=t, id=cid, sent_unix=sent, lifetime_s=life, key=key)


def write_fleet(directory: Path, slot: int) -> Path:
    base = PORTS[0] + 100 * slot
    d = minimal_fleet()
    d["controller"]["rate_hz"] = 50.0
    d["mission"]["duration_s"] = DURATION_S
    for k, v in enumerate(d["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
    d["mesh"] = {"host": "127.0.0.1", "base_port": base + 20}
    d["sitl"] = {
        "bind_host": "127.0.0.1",
        "bind_base_port": base + 10,
        "gcs": False,
        "lockstep_timeout_s": 5.0,
        "params": {"COM_DISARM_LAND": 0.5},
    }
    d["link"] = {"start_at_s": 4.0, "arm_lead_s": 2.5, "land_at_end": True}
    d["mqtt"] = {
        "url": f"mqtt://127.0.0.1:{base + 90}",
        "reconnect_min_s": 0.1,
        "reconnect_max_s": 0.5,
        "keepalive_s": 5,
        "command_auth": "hmac",
        "command_key": KEY.hex(),
    }
    path = directory / "fleet.toml"
    path.write_text(dumps(d, header=f"test_operator_commands, ports {base}..{base + 99}"))
    return path


@dataclass(frozen=True)
class Message:
    wall: float
    topic: str
    body: dict


class Observer:
    """A paho client (its own thread) recording every JSON message of the fleet."""

    def __init__(self, port: int, name: str) -> None:
        self.messages: list[Message] = []
        self._cond = threading.Condition()
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=name, clean_session=True)
        c.max_inflight_messages_set(100)
        c.max_queued_messages_set(0)
        c.on_connect = lambda cl, *_: cl.subscribe(f"quadfleet/{FLEET}/#", qos=1)
        c.on_message = self._on_message
        c.reconnect_delay_set(0.1, 0.5)
        c.connect_async("127.0.0.1", port, keepalive=5)
        c.loop_start()
        self.client = c

    def _on_message(self, _client, _userdata, msg) -> None:
        with contextlib.suppress(ValueError):
            body = json.loads(msg.payload)
            with self._cond:
                self.messages.append(Message(time.time(), msg.topic, body))
                self._cond.notify_all()

    def publish(self, t: str, payload: bytes) -> mqtt.MQTTMessageInfo:
        return self.client.publish(t, payload, qos=1)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or ABORT.is_set():
                    return False
                self._cond.wait(min(left, 0.5))
        return True

    def on(self, t: str, since: float = 0.0) -> list[Message]:
        with self._cond:
            return [m for m in self.messages if m.topic == t and m.wall >= since]

    def acks(self, vid: str, prefix: str = "") -> dict[str, list[Message]]:
        out: dict[str, list[Message]] = {}
        for m in self.on(topic(vid, "ack")):
            if str(m.body.get("id")).startswith(prefix):
                out.setdefault(m.body["id"], []).append(m)
        return out

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.disconnect()
        self.client.loop_stop()


@dataclass
class Flight:
    name: str
    out: Path
    config: Path
    observer: Observer
    run: SitlRun | None = None
    error: BaseException | None = None
    script_error: BaseException | None = None
    notes: dict = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)

    def mission_time(self, vid: str = "F1") -> float:
        for m in reversed(self.observer.on(topic(vid, "telemetry"))[-5:]):
            return float(m.body["t"])
        return -1e9

    def wait_mission(self, t: float) -> float:
        deadline = time.monotonic() + WALL_BUDGET_S
        while (now := self.mission_time()) < t:
            if ABORT.is_set() or self.done.is_set() or time.monotonic() > deadline:
                raise RuntimeError(f"{self.name}: mission time {t} not reached (at {now:.2f})")
            time.sleep(0.02)
        return now

    def wait_mode(self, vid: str, mode: str) -> float:
        ok = self.observer.wait(
            lambda: any(m.body.get("mode") == mode for m in self.observer.on(topic(vid, "status"))),
            WALL_BUDGET_S,
        )
        assert ok, f"{self.name}: {vid} never reported {mode}"
        return time.time()

    def check(self) -> None:
        assert self.error is None, f"{self.name}: harness failed: {self.error!r}"
        assert self.script_error is None, f"{self.name}: script failed: {self.script_error!r}"
        assert self.run is not None and not self.run.failures, (self.name, self.run.failures)

    def phases(self, vid: str) -> list[tuple[float, str]]:
        path = next((self.out / "logs" / vid).glob(f"{vid}-*.events.csv"))
        with path.open() as fh:
            return [
                (float(e["t"]), e["detail"]) for e in csv.DictReader(fh) if e["kind"] == "phase"
            ]

    def log_text(self, vid: str) -> str:
        return (self.out / "logs" / f"{vid}.log").read_text(errors="replace")


def fleet_command(config: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sitl_bridge.fleet.cli", "command", str(config), *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


# -- the scripts -------------------------------------------------------------------------------


HOSTILE = {
    "stale": (lambda: signed("hold", "h-stale", sent=time.time() - 30.0), "stale: sent 30"),
    "future": (lambda: signed("hold", "h-future", sent=time.time() + 30.0), "in the future"),
    "unsigned": (lambda: signed("hold", "h-unsigned", key=None), "unsigned"),
    "forged": (lambda: signed("hold", "h-forged", key=bytes(32)), "bad signature"),
    "other-topic": (lambda: signed("hold", "h-other", vid="L1"), "bad signature"),
}


def script_flood(f: Flight) -> None:
    obs = f.observer
    f.notes["flood_t"] = f.wait_mission(FLOOD_AT)
    kinds = ("hold", "start")
    payloads = [signed(kinds[k % 2], f"flood-{k:04d}", life=60.0) for k in range(FLOOD_N)]
    f.notes["flood_start"] = time.time()
    infos = [obs.publish(topic("F1", "command"), p) for p in payloads]
    for info in infos:
        info.wait_for_publish(60)
    f.notes["flood_end"] = end = time.time()
    obs.wait(lambda: len(obs.acks("F1", "flood-")) >= FLOOD_N, 60)
    acked = obs.acks("F1", "flood-")
    f.notes["last_ack_after_s"] = max(m[-1].wall for m in acked.values()) - end
    # The exact last payload again: a replay (well within its 60 s lifetime).
    f.notes["replay_sent"] = time.time()
    obs.publish(topic("F1", "command"), payloads[-1]).wait_for_publish(10)
    for make, _ in HOSTILE.values():
        obs.publish(topic("F1", "command"), make()).wait_for_publish(10)
    obs.wait(lambda: len(obs.acks("F1", "h-")) >= len(HOSTILE), 30)
    obs.wait(lambda: len(obs.acks("F1", "flood-0999").get("flood-0999", [])) >= 2, 30)
    f.notes["hostile_acked"] = time.time()
    f.notes["landing_seen"] = f.wait_mode("F1", "landing")
    obs.publish(topic("F1", "command"), signed("start", "late-start")).wait_for_publish(10)
    obs.wait(lambda: "late-start" in obs.acks("F1", "late-"), 30)


def script_cli(f: Flight) -> None:
    f.notes["land_t"] = f.wait_mission(CLI_LAND_AT)
    f.notes["land"] = fleet_command(f.config, "land", "--vehicle", "F1", "--wait-ack", "60")
    f.wait_mode("F1", "done")
    f.observer.wait(
        lambda: any(
            m.body.get("status") == "offline" for m in f.observer.on(topic("F1", "status"))
        ),
        60,
    )
    f.notes["late_hold"] = fleet_command(f.config, "hold", "--vehicle", "F1", "--wait-ack", "2")


SCRIPTS = {"flood": script_flood, "cli": script_cli}


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> Iterator[dict[str, Flight]]:
    find_mosquitto()
    root = tmp_path_factory.mktemp("operator_commands")
    ABORT.clear()
    out: dict[str, Flight] = {}
    started = time.monotonic()
    with contextlib.ExitStack() as stack:
        for slot, name in enumerate(SCRIPTS):
            d = root / name
            d.mkdir()
            stack.enter_context(FixedPortBroker(d, PORTS[0] + 100 * slot + 90))
            observer = Observer(PORTS[0] + 100 * slot + 90, f"{name}-observer-{os.getpid()}")
            stack.callback(observer.close)
            out[name] = Flight(name, d, write_fleet(d, slot), observer)

        stack.enter_context(flying(out, lambda f: SCRIPTS[f.name](f), ABORT, WALL_BUDGET_S))
        print(f"\n{len(out)} flights in {time.monotonic() - started:.1f} s of wall time")
        yield out


# -- the flood ---------------------------------------------------------------------------------


def test_a_flood_of_commands_has_no_effect_after_it_ends(flights):
    f = flights["flood"]
    f.check()
    obs, n = f.observer, f.notes
    acked = obs.acks("F1", "flood-")
    assert len(acked) == FLOOD_N, len(acked)
    first = {cid: msgs[0].body for cid, msgs in acked.items()}
    assert all(len(msgs) == 1 for cid, msgs in acked.items() if cid != "flood-0999")
    verdicts = Counter(
        "ok" if b["ok"] else b["error"].split(":")[0].split(" by ")[0] for b in first.values()
    )
    assert first["flood-0999"]["ok"] is True, first["flood-0999"]  # the last one won
    # The flood's end at the vehicle: the first telemetry after all 1,000 had arrived (the
    # broker hands them over at the companion's pace, after the sender's last PUBACK).
    telemetry = [m.body for m in obs.on(topic("F1", "telemetry"))]
    arrived = next(b["wall_time"] for b in telemetry if b["bus"]["received"] >= FLOOD_N)
    # One second later nothing is queued: the bus is empty, and the director holds at most
    # the flood's last command (a start), waiting for the mode change in progress.
    later = [b for b in telemetry if b["wall_time"] >= arrived + 1.0]
    assert later, "no telemetry after the flood"
    print(
        f"\nflood: all in at F1 {arrived - n['flood_end']:.2f} s after the sender's last PUBACK "
        f"(wall, loaded box); 1 s later: {later[0]['bus']}, mode {later[0]['mode']}"
    )
    assert later[0]["bus"]["queued"] == 0, later[0]["bus"]
    assert later[0]["bus"]["pending"] in (None, "start"), later[0]["bus"]
    # From then on: at most the change in progress and the last start, then the vehicle flies
    # (the last command's state) and only the mission's end changes that.
    phases = f.phases("F1")
    after = [p for t, p in phases if t > later[0]["t"]]
    resume = "flying: resumed by operator"
    # A lockstep mission can run faster than the wall clock: the flood's last second may end
    # after the landing began, so the end of the mission may already be behind ``later[0]``.
    end = ["landing: mission complete", "done: landed and disarmed"]
    k = next((i for i, p in enumerate(after) if p in end), len(after))
    assert after[:k] in ([], [resume], ["holding: operator", resume]), after
    assert after[k:] == end[len(end) - len(after[k:]) :], after
    everything = [p for _, p in phases]
    assert everything[-2:] == end, everything
    assert everything[-3].startswith("flying"), everything  # the mission ended flying
    toggles = [f"{t:.2f} {p.split(':')[0]}" for t, p in phases if p.endswith(" operator")]
    print(
        f"{FLOOD_N} commands in {n['flood_end'] - n['flood_start']:.2f} s wall (from t = "
        f"{n['flood_t']:.2f} s): {dict(verdicts)}; phase changes {toggles}; last ack "
        f"{n['last_ack_after_s']:.2f} s after the flood (wall, loaded box); telemetry 1 s "
        f"after: {later[0]['bus']}"
    )


def test_replayed_stale_future_unsigned_and_forged_commands_are_refused(flights):
    f = flights["flood"]
    f.check()
    replays = f.observer.acks("F1", "flood-0999")["flood-0999"]
    assert len(replays) == 2 and replays[1].body["ok"] is False, replays
    assert "replay: id 'flood-0999'" in replays[1].body["error"]
    acks = f.observer.acks("F1", "h-")
    for name, (_, needle) in HOSTILE.items():
        cid = "h-other" if name == "other-topic" else f"h-{name}"
        (ack,) = acks[cid]
        assert ack.body["ok"] is False and needle in ack.body["error"], (name, ack.body)
        assert "\n" not in ack.body["error"]
    # None of them held F1: it kept flying until the mission's own end.
    since = f.notes["replay_sent"]
    held = [
        m for m in f.observer.on(topic("F1", "status"), since) if m.body.get("mode") == "holding"
    ]
    assert held == [], held
    refused = f.observer.on(topic("F1", "telemetry"))[-1].body["bus"]["refused"]
    assert refused.get("replay") == 1 and refused.get("unsigned") == 1, refused
    assert refused.get("bad_signature") == 2 and refused.get("stale") == 1, refused
    assert refused.get("future") == 1, refused


def test_no_command_resumes_a_mission_that_has_completed(flights):
    f = flights["flood"]
    f.check()
    (ack,) = f.observer.acks("F1", "late-")["late-start"]
    assert ack.body["ok"] is False, ack.body
    assert "start refused" in ack.body["error"], ack.body
    phases = [p for _, p in f.phases("F1")]
    k = phases.index("landing: mission complete")
    assert phases[k:] == ["landing: mission complete", "done: landed and disarmed"], phases
    print(f"start after the mission's end: {ack.body['error']}")


# -- fleet command -----------------------------------------------------------------------------


def test_fleet_command_land_lands_one_vehicle_and_prints_its_ack(flights):
    f = flights["cli"]
    f.check()
    proc = f.notes["land"]
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("sent land op-") and "(signed, lifetime 5 s)" in lines[0], lines
    assert lines[-1] == "F1: land: ok", lines
    phases = [p for _, p in f.phases("F1")]
    assert "landing: operator" in phases and phases[-1] == "done: landed and disarmed", phases
    for vid in ("L1", "L2"):
        theirs = [p for _, p in f.phases(vid)]
        assert "landing: operator" not in theirs and "landing: mission complete" in theirs
    late = f.notes["late_hold"]
    assert late.returncode == 1 and late.stdout.splitlines()[-1] == (
        "F1: hold: no ack within 2 s"
    ), (late.stdout, late.stderr)
    print(f"fleet command at t = {f.notes['land_t']:.2f} s: {lines}")


def test_fleet_command_refuses_bad_arguments_in_one_line(tmp_path):
    config = write_fleet(tmp_path, 0)
    for args, needle in (
        (("land", "--vehicle", "F9"), "vehicle 'F9' is not in this fleet"),
        (("land", "--lifetime", "nan"), "--lifetime must be in"),
        (("land", "--wait-ack", "0"), "--wait-ack must be in"),
        (("land", "--mqtt", "http://x"), "--mqtt: expected mqtt://"),
        (("fly",), "invalid choice: 'fly'"),
    ):
        proc = fleet_command(config, *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    proc = fleet_command(config, "land", "--mqtt", "mqtt://127.0.0.1:1")
    assert proc.returncode == 3 and "Connection refused" in proc.stderr, proc.stderr
