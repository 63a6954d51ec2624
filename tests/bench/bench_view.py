"""``fleet view``'s display lag for a 32-vehicle fleet at 10 Hz telemetry. Prints, never
asserts on time.

Run: ``.venv/bin/python -m pytest tests/bench/bench_view.py -q -s``.

A real Mosquitto, a real ``fleet view`` process and a real headless Chromium (Playwright): this
process publishes, for each of the 32 vehicles of ``fleet new --leaders 4 --followers 28``,
telemetry shaped as a companion's (every key the companion sends, its mesh ages and per-
neighbour counts of 31 neighbours and a wind estimate included) at 10 Hz, the vehicles spread
over the 100 ms period as unsynchronised companions are, each stamped with its publish time
(``wall_time``, as the bus does). The page records, for every telemetry message it draws, the
time from that stamp to the frame's DOM being built (``window.fleetView.lags``; one machine, one
clock). Printed: the lag's percentiles over the measured window, its median in the first and the
last quarter of it (a view falling behind grows from one to the other), frames drawn per second
and the share of published messages drawn (the page skips states rather than queueing them: flow
control).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import time
import urllib.request
from pathlib import Path

import numpy as np
import paho.mqtt.client as mqtt
import pytest

from sitl_bridge.fleet.generator import generate
from tests.bench.machine import describe
from tests.fixtures.browser import ViewServer, browser
from tests.fixtures.mosquitto import Mosquitto
from tools.proc_cpu import cpu_seconds
from tools.proc_cpu import stat as proc_stat

pytestmark = pytest.mark.timeout(300)

LEADERS, FOLLOWERS = 4, 28
RATE_HZ = 10.0
WARMUP_S = 3.0
MEASURE_S = 20.0


def telemetry(vid: str, ids: list[str], seq: int, t: float, k: int) -> bytes:
    """One companion-shaped message: a vehicle circling its start point."""
    a = 0.5 * t + k
    pos = [math.cos(a) + 3 * (k % 8), math.sin(a) + 3 * (k // 8), 1.0]
    vel = [-0.5 * math.sin(a), 0.5 * math.cos(a), 0.0]
    body = {
        "vehicle": vid, "fleet": "bench", "seq": seq, "wall_time": time.time(),
        "t": t, "mode": "flying", "position": pos, "velocity": vel, "yaw": a, "yaw_rate": 0.5,
        "desired": [*pos, a], "error": [0.01, -0.01, 0.0, 0.0], "sigma": [0.0] * 4,
        "gains": [0.5, 0.5, 0.4, 0.1], "command": [0.1, 0.1, 0.0, 0.0],
        "degradation": "nominal", "errors": [],
        "link": {"autopilot_mode": "OFFBOARD", "armed": True, "received": 100 * seq, "bad": 0,
                 "dropped": {}, "latency_p50_ms": 0.4, "latency_p99_ms": 1.2,
                 "deadline_misses": 0},
        "mesh": {"lost": [], "datagrams": 31 * seq, "accepted": 31 * seq, "dropped": {},
                 "clock_offset_ms": {}, "clock_warning": [], "shed": {},
                 "ages": {o: 0.02 for o in ids if o != vid},
                 "peers": {o: [250 * seq, 250 * seq] for o in ids if o != vid}},
        "wind": {"velocity": [0.7, 0.7, 0.0], "var_horiz": 0.05, "age_s": 0.05},
        "bus": {"received": 0, "queued": 0, "pending": None, "refused": {}},
        "extra": {"safety_interventions": 0},
    }  # fmt: skip
    return json.dumps(body, separators=(",", ":")).encode()


def publish(port: int, ids: list[str], stop, published) -> None:
    """Every vehicle at RATE_HZ, offset k / N of a period from one another (its own process,
    so the browser's driver in this one cannot delay it)."""
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="bench-fleet")
    client.connect("127.0.0.1", port)
    client.loop_start()
    n, period = len(ids), 1.0 / RATE_HZ
    start, tick = time.monotonic(), 0
    try:
        while not stop.is_set():
            for k, vid in enumerate(ids):
                delay = start + (tick + k / n) * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                payload = telemetry(vid, ids, tick + 1, tick * period, k)
                client.publish(f"quadfleet/bench/{vid}/telemetry", payload, qos=0)
                with published.get_lock():
                    published.value += 1
            tick += 1
    finally:
        client.loop_stop()
        client.disconnect()


def test_display_lag_32_vehicles_at_10_hz(tmp_path: Path) -> None:
    text = generate(LEADERS, FOLLOWERS, safety_distance_m=0.3, duration_s=60.0)
    config = tmp_path / "fleet.toml"
    with Mosquitto(tmp_path) as broker:
        config.write_text(_with_mqtt(text, broker.url()))
        from companion.config import load_fleet_config

        ids = list(load_fleet_config(config).ids)
        assert len(ids) == LEADERS + FOLLOWERS
        with ViewServer(str(config), log=tmp_path / "view.log") as view, browser() as b:
            page = b.new_page(viewport={"width": 1500, "height": 1000})
            page.goto(view.url)
            rows = "#vehicles tbody tr"
            page.wait_for_function(f"document.querySelectorAll('{rows}').length == {len(ids)}")
            ctx = multiprocessing.get_context("spawn")
            stop, count = ctx.Event(), ctx.Value("q", 0)
            pub = ctx.Process(target=publish, args=(broker.port, ids, stop, count), daemon=True)
            pub.start()
            try:
                time.sleep(WARMUP_S)
                page.evaluate("() => { window.fleetView.lags = []; window.fleetView.renders = 0; }")
                published0, t0 = count.value, time.monotonic()
                cpu0, browser0 = _cpu_s(view.proc.pid), _browser_cpu_s()
                time.sleep(MEASURE_S)
                cpu = _cpu_s(view.proc.pid) - cpu0
                browser_cpu = _browser_cpu_s() - browser0
                health = json.loads(urllib.request.urlopen(view.url + "api/health").read())
                lags = np.array(page.evaluate("() => window.fleetView.lags"))
                renders = page.evaluate("() => window.fleetView.renders")
                elapsed, published = time.monotonic() - t0, count.value - published0
            finally:
                stop.set()
                pub.join(10)
                if pub.is_alive():
                    pub.kill()
                    pub.join(5)
    assert lags.size > 0, "the page drew no telemetry"
    arrival = np.array(health["arrival_lag_s"])
    ms = 1e3 * lags
    q = max(1, ms.size // 4)
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    print(
        f"\n{describe()}\nfleet view, {len(ids)} vehicles x {RATE_HZ:g} Hz telemetry "
        f"({published / elapsed:.0f} msg/s published over {elapsed:.1f} s), real Mosquitto, "
        f"headless Chromium:\n"
        f"  display lag publish -> page: p50 {p50:.1f} ms, p95 {p95:.1f} ms, p99 {p99:.1f} ms, "
        f"max {ms.max():.1f} ms\n"
        f"  median lag first quarter {np.median(ms[:q]):.1f} ms, last quarter "
        f"{np.median(ms[-q:]):.1f} ms (growing = falling behind)\n"
        f"  {renders / elapsed:.1f} frames/s; {lags.size} of {published} messages drawn "
        f"({100 * lags.size / max(published, 1):.0f} %; the rest superseded before a frame)\n"
        f"  of which publish -> the view's model (broker, sockets, its queue): p50 "
        f"{1e3 * np.median(arrival):.1f} ms, p95 {1e3 * np.percentile(arrival, 95):.1f} ms "
        f"(its last {arrival.size} messages)\n"
        f"  the view's process: {1e3 * cpu / max(published, 1):.2f} ms CPU per message "
        f"({100 * cpu / elapsed:.0f} % of a core); {health['superseded']} telemetry messages "
        f"superseded in its queue by a newer one of the same vehicle\n"
        f"  Chromium (all its processes): {100 * browser_cpu / elapsed:.0f} % of a core, "
        f"{1e3 * browser_cpu / max(renders, 1):.1f} ms CPU per frame"
    )


def _stat(pid: int) -> tuple[str, int, float]:
    """(command name, parent pid, user + system CPU seconds) of a process (/proc/PID/stat)."""
    name, fields = proc_stat(pid)
    return name, int(fields[1]), cpu_seconds(fields)


def _cpu_s(pid: int) -> float:
    return _stat(pid)[2]


def _browser_cpu_s() -> float:
    """CPU seconds of this process's Chromium descendants (the browser and its renderers)."""
    procs = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                procs[int(entry.name)] = _stat(int(entry.name))
            except (OSError, ValueError, IndexError):
                continue
    total = 0.0
    for pid, (name, _, cpu) in procs.items():
        p, ours = pid, False
        while p in procs and p > 1:
            p = procs[p][1]
            if p == os.getpid():
                ours = True
                break
        if ours and "chrom" in name.lower():
            total += cpu
    return total


def _with_mqtt(text: str, url: str) -> str:
    import tomllib

    from sitl_bridge.toml_write import dumps

    data = tomllib.loads(text)
    data["fleet"]["name"] = "bench"
    data["mqtt"] = {"url": url}
    return dumps(data, header="bench_view")
