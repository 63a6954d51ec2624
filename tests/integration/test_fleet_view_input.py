"""``fleet view`` against hostile input: malformed MQTT payloads on a real Mosquitto, bad HTTP
requests, bad run directories, bad arguments and a port already taken.

Each is one line (on stderr, in ``/api/health`` or as the HTTP error's text) and harms
nothing: the view keeps serving and the next valid message is drawn.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet
from tests.fixtures.browser import ViewServer
from tests.fixtures.mosquitto import Mosquitto

pytestmark = pytest.mark.timeout(180)

HOSTILE = [
    ("L1", "telemetry", b"not json"),
    ("L1", "telemetry", b'{"t": NaN, "mode": "flying"}'),
    ("L1", "telemetry", b'{"t": "soon", "mode": "flying"}'),
    ("L1", "telemetry", b'{"t": 1.0, "position": [1, 2]}'),
    ("L1", "telemetry", b'{"t": 1.0, "position": ["a", 0, 0]}'),
    ("L1", "telemetry", b'{"t": 1e999}'),
    ("L1", "telemetry", b"[1, 2, 3]"),
    ("L1", "telemetry", b"\xff\xfe"),
    ("L1", "telemetry", b"[" * 100_000),
    ("L1", "status", b'{"status": "exploded"}'),
    ("L1", "ack", b'{"id": "x", "ok": "yes"}'),
    ("ZZ", "telemetry", b'{"t": 1.0, "mode": "flying"}'),
]
VALID = b'{"t": 3.5, "mode": "flying", "seq": 7, "wall_time": 1.0, "position": [1.25, -0.5, 1.0]}'


def fleet_view(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sitl_bridge.fleet.cli", "view", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def one_line_error(r: subprocess.CompletedProcess, needle: str) -> None:
    assert r.returncode != 0, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0], lines[0]


def fleet_file(tmp_path: Path, url: str | None) -> Path:
    d = minimal_fleet()
    if url is not None:
        d["mqtt"] = {"url": url, "reconnect_min_s": 0.1, "reconnect_max_s": 0.5}
    path = tmp_path / "fleet.toml"
    path.write_text(dumps(d, header="test_fleet_view_input"))
    return path


def get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def post(url: str, body: bytes, content_type="application/json", origin=None) -> tuple[int, str]:
    req = urllib.request.Request(url, data=body, method="POST")
    req.add_header("Content-Type", content_type)
    if origin:
        req.add_header("Origin", origin)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def test_malformed_mqtt_payloads_are_counted_and_the_next_valid_one_is_drawn(tmp_path):
    with Mosquitto(tmp_path) as broker:
        config = fleet_file(tmp_path, broker.url())
        with ViewServer(str(config), log=tmp_path / "view.log") as view:
            pub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="hostile")
            pub.connect(broker.host, broker.port)
            pub.loop_start()
            try:
                deadline = time.monotonic() + 120
                while not get(view.url + "api/health")["broker_connected"]:
                    assert time.monotonic() < deadline, "the view never connected"
                    time.sleep(0.1)
                # One at a time: a loaded view would otherwise let the next telemetry of the
                # same topic supersede one still queued (LatestTelemetryQueue), never read.
                sent = [*HOSTILE, ("F1", "telemetry", VALID)]
                for k, (vid, kind, payload) in enumerate(sent, 1):
                    pub.publish(f"quadfleet/mini/{vid}/{kind}", payload, qos=1).wait_for_publish(10)
                    deadline = time.monotonic() + 120
                    while (h := get(view.url + "api/health"))["messages"] < k:
                        assert time.monotonic() < deadline, h
                        time.sleep(0.05)
                assert h["superseded"] == 0, h
            finally:
                pub.loop_stop()
                pub.disconnect()
            assert h["malformed"] == len(HOSTILE), h
            assert "\n" not in h["last_error"] and len(h["last_error"]) < 500, h
            assert "ZZ" in h["last_error"] and "not in the fleet file" in h["last_error"], h
            snap = _one_snapshot(view.url)
            f1, l1 = snap["vehicles"]["F1"], snap["vehicles"]["L1"]
            assert f1["position"] == [1.25, -0.5, 1.0] and f1["t"] == 3.5, f1
            assert l1["seen"] is False and "position" not in l1, l1  # nothing hostile drawn
            assert view.proc is not None and view.proc.poll() is None


def _one_snapshot(url: str) -> dict:
    import asyncio

    import aiohttp

    async def fetch() -> dict:
        async with aiohttp.ClientSession() as s, s.ws_connect(url + "ws") as ws:
            return json.loads(await ws.receive_str())

    return asyncio.run(fetch())


def test_bad_command_requests_are_refused_with_one_line(tmp_path):
    with Mosquitto(tmp_path) as broker:
        config = fleet_file(tmp_path, broker.url())
        with ViewServer(str(config), "--wait-ack", "1", log=tmp_path / "view.log") as view:
            url = view.url + "api/command"
            cases = [
                (b'{"action": "land", "vehicle": null}', "application/json", None, 400, "confirm"),
                (b'{"action": "fly", "vehicle": "F1"}', "application/json", None, 400, "action"),
                (b'{"action": "land", "vehicle": "F9"}', "application/json", None, 400, "vehicle"),
                (b"land", "application/json", None, 400, "not JSON"),
                (b'["land"]', "application/json", None, 400, "object"),
                (b'{"action": "land", "vehicle": "F1"}', "text/plain", None, 415, "json"),
                (b'{"action": "land", "vehicle": "F1"}', "application/json",
                 "http://evil.example", 403, "own page"),
                (b"{" + b" " * 10_000 + b"}", "application/json", None, 413, ""),
            ]  # fmt: skip
            for body, kind, origin, status, needle in cases:
                code, text = post(url, body, kind, origin)
                assert code == status, (body[:40], code, text)
                assert needle.lower() in text.lower() and "\n" not in text.strip(), text
            # Good ones still go (no vehicle answers here: each is shown silent after --wait-ack)
            code, _ = post(url, b'{"action": "land", "vehicle": "F1"}')
            assert code == 202
            code, _ = post(url, b'{"action": "hold", "vehicle": null, "confirm": true}')
            assert code == 202
            deadline = time.monotonic() + 120
            while len(log := [c for c in _one_snapshot(view.url)["commands"] if c["done"]]) < 2:
                assert time.monotonic() < deadline, log
                time.sleep(0.5)
            by_target = {c["target"]: c for c in log}
            assert by_target["F1"]["silent"] == ["F1"] and by_target["F1"]["action"] == "land"
            assert by_target["fleet"]["silent"] == ["L1", "L2", "F1"], by_target["fleet"]
            assert all(c["id"].startswith("op-") and c["error"] is None for c in log), log


def _csv(path: Path, text: str) -> Path:
    path.mkdir()
    (path / "states.csv").write_text(text)
    return path


def test_bad_run_directories_are_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [
        (tmp_path / "nope", "no such fleet file or run directory"),
        (empty, "no states.csv"),
        (_csv(tmp_path / "hdr", "a,b,c\n1,2,3\n"), "no column 't'"),
        (_csv(tmp_path / "num", "t,vehicle,x,y,z\n0,L1,1,2,oops\n"), "column z"),
        (_csv(tmp_path / "short", "t,vehicle,x,y,z\n0,L1,1,2\n"), "4 fields, expected 5"),
        (_csv(tmp_path / "rows", "t,vehicle,x,y,z\n"), "no rows"),
        (_csv(tmp_path / "back", "t,vehicle,x,y,z\n1,L1,0,0,0\n0,L1,0,0,0\n"), "increasing"),
    ]
    for path, needle in cases:
        one_line_error(fleet_view(str(path)), needle)


def test_bad_arguments_are_one_line_errors(tmp_path):
    config = fleet_file(tmp_path, None)
    one_line_error(fleet_view(str(config), "--port", "70000"), "65535")
    one_line_error(fleet_view(str(config), "--port", "x"), "port number")
    one_line_error(fleet_view(str(config), "--lost-after", "-1"), "> 0")
    one_line_error(fleet_view(str(config), "--mesh-loss", "100"), "below 100")
    one_line_error(fleet_view(str(config), "--mesh-loss", "nan"), "> 0")
    one_line_error(fleet_view(str(config), "--mesh-window", "0"), "> 0")
    one_line_error(fleet_view(str(config)), "no [mqtt] section")
    one_line_error(fleet_view(str(config), "--mqtt", "http://x"), "--mqtt")
    (tmp_path / "bad.toml").write_text("[fleet\n")
    one_line_error(fleet_view(str(tmp_path / "bad.toml"), "--mqtt", "mqtt://127.0.0.1:1"), "")


def test_a_port_in_use_is_a_one_line_error(tmp_path):
    config = fleet_file(tmp_path, "mqtt://127.0.0.1:1")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = fleet_view(str(config), "--port", str(port))
    one_line_error(r, "address already in use")
    assert r.returncode == 1
