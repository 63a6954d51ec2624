"""``fleet view`` in a real headless Chromium, on a real lockstep fleet over a real Mosquitto.

One flight of four vehicles (leaders L1, L2; followers F1, F2 between them; 50 Hz control, a
12 s mission) flies as ``fleet sitl --lockstep --mqtt URL --kill F2@8`` (one ``sitl-bridge``
and one ``companion`` process per vehicle); commands must be HMAC-signed. ``fleet view`` runs
as its own process and the browser (Playwright driving apt's Chromium) watches it:

- the page has one row per vehicle of the fleet file, no more;
- at mission times 2, 4 and 6 s (as the page shows them) every vehicle's displayed x, y, z
  agree with the bridge's ground truth (``states.csv``, mission time) within 0.05 m, and they
  moved (the take-off climbs 1 m in 3 s);
- a click on F1's ``land`` at 5 s: F1's ack appears in the command log, and the ground truth
  has F1 down while the leaders still fly;
- a fleet-wide ``hold`` opens a confirmation; cancelling it sends nothing;
- F2's companion SIGKILLed at 8 s: its last will reaches the page, which raises the "F2 lost
  (offline)" banner (the silence rule is set to 120 s here, so only the will can raise it);
- afterwards ``fleet view OUT`` replays the run: scrubbed to 6.0 s, the table shows the states
  of ``states.csv`` at that time (to the displayed 3 decimals);
- wind: the fleet flies in a steady 1 m/s from 225° with drag fusion on (``EKF2_DRAG_CTRL`` 1),
  so every emulated PX4 streams WIND_COV once airborne. Before take-off the page says "no
  estimate"; at 4 and 6 s the wind shown (the mean of the companions' relayed estimates, header
  text and the top view's arrow) is the fleet file's within WIND_TOLERANCE; the replay shows
  states.csv's wind the same way;
- mesh loss: at 4 and 6 s every vehicle's row shows its loss from each of the 3 others
  (``--mesh-window 10``), at most 5 % on loopback, and no link-degraded banner.

The screenshot of the live page (banner raised) goes to the test's directory, and to
``docs/img/fleet-view.png`` (the README's) with ``QUADFLEET_UPDATE_SCREENSHOT=1``, so that a run
of ``make test`` leaves the checkout clean.
Lockstep makes the flight independent of this loaded machine's speed; nothing here asserts a
wall-clock time.
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.toml_write import dumps
from tests.conftest import REPO, minimal_fleet
from tests.fixtures.browser import ViewServer, browser, find_chromium
from tests.fixtures.mosquitto import Mosquitto, find_mosquitto
from tests.integration.test_fleet_sitl import port_block  # noqa: F401 (a fixture)

pytestmark = pytest.mark.timeout(900)

MISSION_S = 12.0
START_AT_S = 4.5
SAMPLE_AT = (2.0, 4.0, 6.0)
LAND_AT = 5.0
KILL = ("F2", 8.0)
REPLAY_AT = 6.0
TOLERANCE_M = 0.05
"""Telemetry's position is the companion's newest state (one 20 ms tick behind the bridge at
most, < 0.5 m/s here) shown to 3 decimals: a few millimetres; 0.05 m is the bound the bus's
own test (test_companion_flight) holds telemetry to."""
KEY = "7c" * 32
SCREENSHOT = REPO / "docs" / "img" / "fleet-view.png"
"""The README's screenshot, refreshed by a run with ``QUADFLEET_UPDATE_SCREENSHOT=1``."""
WALL_BUDGET_S = 400.0
WIND = {"speed": 1.0, "from_deg": 225.0}
WIND_TOLERANCE = {"speed_m_s": 0.02, "deg": 1.0}
"""The emulated estimate is the plant's steady wind (no gusts: sigma 0), shown to 2 decimals of
a m/s and whole degrees: the bounds are the display's rounding plus margin."""


def write_fleet(directory: Path, base: int, broker: Mosquitto) -> Path:
    d = minimal_fleet()
    d["vehicles"].append(
        {
            "id": "F2",
            "role": "follower",
            "neighbours": ["L1", "L2"],
            "initial": [0.0, 1.0, 0.0, 0.0],
        }
    )
    for k, v in enumerate(d["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
    d["controller"]["rate_hz"] = 50.0
    d["mission"]["duration_s"] = MISSION_S
    d["mesh"] = {"host": "127.0.0.1", "base_port": base + 40}
    d["sitl"] = {
        "bind_host": "127.0.0.1",
        "bind_base_port": base + 20,
        "gcs": False,
        "lockstep_timeout_s": 5.0,
        "params": {"COM_DISARM_LAND": 0.5, "EKF2_DRAG_CTRL": 1},
    }
    d["wind"] = {
        "model": "von_karman", "start_s": 0.0, "mean_speed_m_s": WIND["speed"],
        "mean_from_deg": WIND["from_deg"], "sigma_m_s": [0.0, 0.0, 0.0],
    }  # fmt: skip
    d["link"] = {"start_at_s": START_AT_S, "arm_lead_s": 2.5, "land_at_end": False}
    d["mqtt"] = {
        "url": broker.url(),
        "reconnect_min_s": 0.1,
        "reconnect_max_s": 0.5,
        "keepalive_s": 5,
        "telemetry_hz": 10.0,
        "command_auth": "hmac",
        "command_key": KEY,
    }
    path = directory / "fleet.toml"
    path.write_text(dumps(d, header=f"test_fleet_view, ports {base}..{base + 99}"))
    return path


def truth(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """states.csv per vehicle: t, x, y, z as arrays."""
    out: dict[str, dict[str, list]] = {}
    with path.open() as fh:
        for row in csv.DictReader(fh):
            v = out.setdefault(row["vehicle"], {"t": [], "x": [], "y": [], "z": []})
            for k in v:
                v[k].append(float(row[k]))
    return {vid: {k: np.array(a) for k, a in v.items()} for vid, v in out.items()}


SHOWN_JS = """() => {
  const snap = window.fleetView.snap; if (!snap) return null;
  const rows = {};
  for (const tr of document.querySelectorAll('#vehicles tbody tr')) {
    const cell = (f) => tr.querySelector(`td[data-field="${f}"]`).textContent;
    const v = snap.vehicles[tr.dataset.vehicle] || {};
    rows[tr.dataset.vehicle] = {t: v.t ?? null, x: cell('x'), y: cell('y'), z: cell('z'),
                                phase: cell('phase'), lost: tr.classList.contains('lost'),
                                wind: cell('wind'), loss: cell('loss')};
  }
  return {t: snap.t, rows, banner: document.getElementById('banner').innerText,
          bannerShown: !document.getElementById('banner').hidden,
          wind: document.getElementById('wind').innerText,
          arrow: document.querySelector('#top [data-wind-arrow]')?.dataset.windArrow ?? null};
}"""


def shown(page) -> dict | None:
    return page.evaluate(SHOWN_JS)


def wait_page(
    page, predicate, what: str, done: threading.Event | None = None, budget=WALL_BUDGET_S
):
    deadline = time.monotonic() + budget
    while time.monotonic() < deadline:
        s = shown(page)
        if s is not None and predicate(s):
            return s
        if done is not None and done.is_set():
            break
        page.wait_for_timeout(50)
    raise AssertionError(f"the page never showed {what}: last {shown(page)}")


@pytest.fixture(scope="module")
def flight(tmp_path_factory, port_block) -> Iterator[dict]:  # noqa: F811
    find_mosquitto()
    find_chromium()
    root = tmp_path_factory.mktemp("fleet_view")
    out = root / "run"
    notes: dict = {"samples": []}
    notes["screenshot"] = (
        SCREENSHOT if os.environ.get("QUADFLEET_UPDATE_SCREENSHOT") else root / "fleet-view.png"
    )
    with contextlib.ExitStack() as stack:
        broker = stack.enter_context(Mosquitto(root))
        config = write_fleet(root, port_block(), broker)
        notes["config"] = config
        # Lost by its last will only: on this loaded box a starved companion can fall silent
        # for seconds of wall time without dying (lockstep waits for it), which the default
        # 3 s silence rule would rightly report, but not what this test is about.
        view = stack.enter_context(
            ViewServer(
                str(config), "--lost-after", "120", "--mesh-window", "10", log=root / "view.log"
            )
        )
        b = stack.enter_context(browser())
        page = b.new_page(viewport={"width": 1500, "height": 880})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(view.url)
        page.wait_for_selector("#vehicles tbody tr")
        notes["rows"] = page.eval_on_selector_all(
            "#vehicles tbody tr", "rows => rows.map(r => r.dataset.vehicle)"
        )
        sitl = subprocess.Popen(
            [
                sys.executable, "-m", "sitl_bridge.fleet.cli", "sitl", str(config),
                "--out", str(out), "--lockstep", "--mqtt", broker.url(), "--no-sim",
                "--kill", f"{KILL[0]}@{KILL[1]:g}", "--timeout", str(int(WALL_BUDGET_S)),
            ],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        stack.callback(_stop, sitl)
        done = threading.Event()
        reader = threading.Thread(target=_drain, args=(sitl, notes, done), daemon=True)
        reader.start()
        _script(page, notes, done)
        sitl.wait(timeout=WALL_BUDGET_S)
        reader.join(10)
        notes["sitl_rc"] = sitl.returncode
        notes["page_errors"] = errors
        notes["out"] = out
        with ViewServer(str(out), log=root / "replay.log") as replay:
            notes["replay"] = _replay(b.new_page(), replay.url)
        yield notes


def _replay(page, url: str) -> dict:
    """The run replayed, scrubbed to REPLAY_AT."""
    page.goto(url)
    page.wait_for_selector("#scrub")
    wait_page(page, lambda s: s["t"] is not None, "the replay's first frame", budget=30)
    page.fill("#scrub", str(REPLAY_AT))
    page.dispatch_event("#scrub", "input")
    near = lambda s: abs(s["t"] - REPLAY_AT) < 0.011  # noqa: E731
    return wait_page(page, near, "the scrubbed frame", budget=30)


def _drain(proc: subprocess.Popen, notes: dict, done: threading.Event) -> None:
    notes["sitl_output"] = proc.stdout.read() if proc.stdout else ""
    done.set()


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _script(page, notes: dict, done: threading.Event) -> None:
    """What the operator does while the fleet flies (mission times as the page shows them)."""
    ids = ("L1", "L2", "F1", "F2")
    notes["before_takeoff"] = wait_page(
        page, lambda s: all(s["rows"][v]["phase"] != "–" for v in ids), "every vehicle", done
    )
    for at in SAMPLE_AT:
        s = wait_page(
            page,
            lambda s, at=at: all((s["rows"][v]["t"] or -1e9) >= at for v in ids),
            f"every vehicle at t >= {at}",
            done,
        )
        notes["samples"].append(s)
        if at == 4.0:
            wait_page(page, lambda s: (s["rows"]["F1"]["t"] or 0) >= LAND_AT, "F1 at 5 s", done)
            page.click('button[data-action="land"][data-vehicle="F1"]')
            notes["land_clicked"] = shown(page)
    ack = page.wait_for_selector(
        'li[data-action="land"][data-target="F1"] [data-ack="F1"]', timeout=120_000
    )
    notes["land_ack"] = ack.inner_text()
    # A fleet-wide command asks first; cancelled, nothing is sent.
    before = page.locator("#commands li").count()
    page.click('button[data-fleet-action="hold"]')
    notes["confirm_open"] = page.is_visible("#confirm")
    notes["confirm_text"] = page.inner_text("#confirm-text")
    page.click("#confirm-no")
    page.wait_for_timeout(1000)
    notes["confirm_closed"] = not page.is_visible("#confirm")
    notes["commands_after_cancel"] = page.locator("#commands li").count() - before
    s = wait_page(
        page, lambda s: "F2 lost (offline)" in s["banner"] and s["bannerShown"], "F2's banner"
    )
    notes["lost"] = s
    notes["screenshot"].parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(notes["screenshot"]))


def test_the_page_shows_every_vehicle_of_the_fleet_file(flight):
    assert flight["rows"] == ["L1", "L2", "F1", "F2"]
    assert flight["page_errors"] == []


def test_positions_move_and_agree_with_the_ground_truth(flight):
    assert flight["sitl_rc"] is not None, flight.get("sitl_output", "")[-3000:]
    gt = truth(flight["out"] / "states.csv")
    worst = 0.0
    for s in flight["samples"]:
        for vid, row in s["rows"].items():
            k = int(np.argmin(np.abs(gt[vid]["t"] - row["t"])))
            assert abs(gt[vid]["t"][k] - row["t"]) < 0.011, (vid, row["t"], gt[vid]["t"][k])
            shown_p = np.array([float(row[a]) for a in "xyz"])
            true_p = np.array([gt[vid][a][k] for a in "xyz"])
            err = float(np.linalg.norm(shown_p - true_p))
            worst = max(worst, err)
            assert err < TOLERANCE_M, (vid, row, true_p)
    first, last = flight["samples"][0]["rows"], flight["samples"][-1]["rows"]
    moved = {
        vid: float(np.linalg.norm([float(last[vid][a]) - float(first[vid][a]) for a in "xyz"]))
        for vid in first
    }
    # Every row changed (the display shows mm), and the fleet really flew: a follower already
    # hovering at its containment point by t = 2 s may move less than 0.1 m (0.098 m seen).
    assert all(m > 0.01 for m in moved.values()), moved
    assert max(moved.values()) > 0.1, moved
    print(f"\nshown vs ground truth at t = {SAMPLE_AT}: worst {worst:.4f} m (bound {TOLERANCE_M})")


def test_a_land_click_lands_that_vehicle_and_its_ack_appears(flight):
    assert flight["land_ack"] == "F1: ok", flight["land_ack"]
    gt = truth(flight["out"] / "states.csv")
    clicked = flight["land_clicked"]["rows"]["F1"]["t"]
    f1, l1 = gt["F1"], gt["L1"]
    # F1 on the ground (its initial z is 0) before the mission's end, the leaders still up.
    down = f1["t"][(f1["z"] < 0.05) & (f1["t"] > clicked)]
    assert down.size, "F1 never came down"
    at = float(down[0])
    k = int(np.argmin(np.abs(l1["t"] - at)))
    assert at < MISSION_S and l1["z"][k] > 0.8, (at, l1["z"][k])
    print(f"land clicked at t = {clicked:.2f} s; F1 down at {at:.2f} s, L1 at {l1['z'][k]:.2f} m")


def test_fleet_wide_commands_need_a_confirmation(flight):
    assert flight["confirm_open"] is True
    assert "all 4 vehicles" in flight["confirm_text"], flight["confirm_text"]
    assert flight["confirm_closed"] is True
    assert flight["commands_after_cancel"] == 0


def test_a_lost_vehicle_raises_the_banner(flight):
    s = flight["lost"]
    assert s["rows"]["F2"]["lost"] is True
    assert all(not s["rows"][v]["lost"] for v in ("L1", "L2")), s["rows"]
    shot = flight["screenshot"]
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_a_replay_scrubs_to_a_time_and_shows_the_states_of_states_csv(flight):
    gt = truth(flight["out"] / "states.csv")
    s = flight["replay"]
    assert abs(s["t"] - REPLAY_AT) < 0.011, s["t"]
    assert set(s["rows"]) == set(gt)
    for vid, row in s["rows"].items():
        k = int(np.searchsorted(gt[vid]["t"], s["t"] + 1e-9, side="right")) - 1
        for a in "xyz":
            assert abs(float(row[a]) - gt[vid][a][k]) <= 0.0006, (vid, a, row, gt[vid][a][k])


WIND_TEXT = re.compile(r"wind (\d+\.\d+) m/s from (\d+)° \((.*)\)")


def _wind_agrees(text: str, arrow: str | None, source: str) -> tuple[float, float]:
    m = WIND_TEXT.fullmatch(text)
    assert m, text
    speed, from_deg = float(m.group(1)), float(m.group(2))
    assert m.group(3) == source, text
    assert abs(speed - WIND["speed"]) <= WIND_TOLERANCE["speed_m_s"], text
    assert abs(from_deg - WIND["from_deg"]) <= WIND_TOLERANCE["deg"], text
    toward = (WIND["from_deg"] + 180.0) % 360.0
    assert arrow is not None and abs(float(arrow) - toward) <= WIND_TOLERANCE["deg"], arrow
    return speed, from_deg


def test_wind_shown_agrees_with_the_fleet_file_and_none_before_take_off_is_no_estimate(flight):
    pre = flight["before_takeoff"]
    on_ground = [r["z"] == "–" or float(r["z"]) < 0.05 for r in pre["rows"].values()]
    assert all(on_ground), pre["rows"]  # not flown yet (no position yet, or on the ground)
    assert pre["wind"] == "wind: no estimate (no autopilot sends one)", pre["wind"]
    assert pre["arrow"] == "none" and pre["rows"]["L1"]["wind"] == "no estimate", pre
    for s in flight["samples"][1:]:  # 4 and 6 s: every vehicle airborne once
        speed, from_deg = _wind_agrees(s["wind"], s["arrow"], "PX4 estimate, 4 of 4 vehicles")
        assert all(r["wind"] == f"{WIND['speed']:.2f} m/s" for r in s["rows"].values()), s
    r = flight["replay"]
    _wind_agrees(r["wind"], r["arrow"], "simulated, states.csv")
    print(f"\nwind shown {speed:.2f} m/s from {from_deg:.0f}° (fleet file {WIND})")


def test_per_neighbour_mesh_loss_is_shown_for_every_other_vehicle(flight):
    ids = ("L1", "L2", "F1", "F2")
    for s in flight["samples"][1:]:
        for vid, row in s["rows"].items():
            parts = row["loss"].split(" ")
            cells = dict(zip(parts[::2], parts[1::2], strict=True))
            assert set(cells) == set(ids) - {vid}, (vid, row["loss"])
            for sender, text in cells.items():
                assert text.endswith("%") and 0 <= int(text[:-1]) <= 5, (vid, sender, text)
        assert "degraded" not in s["banner"], s["banner"]
