"""``fleet view``'s per-neighbour mesh loss, its link-degraded banner and "no wind estimate", in
a real headless Chromium, from telemetry published through a real Mosquitto.

No fleet flies here: a publisher thread (paho) sends the three vehicles' telemetry at 10 Hz,
shaped as a companion's (``mesh.peers``: per sender ``[received, expected]`` since its first
packet, 5 packets a message as a 50 Hz mesh). The link L1 -> F1 is impaired in three stages,
as a radio would be: healthy (nothing lost), impaired (2 of every 5 packets of L1 lost at F1,
40 %), healed. With ``--mesh-loss 20 --mesh-window 1``:

- healthy: F1's loss cell shows ``L1 0% L2 0%``, no banner; no vehicle sends a wind estimate,
  and the page says "no estimate" (never a zero wind);
- impaired: the banner "F1: mesh link from L1 degraded, 40 % lost over 1 s (threshold 20 %)"
  appears and F1's cell shows L1 at 40 %, marked bad;
- healed: the banner goes once the window has forgotten the losses.

A real fleet's per-neighbour loss and wind are checked in test_fleet_view.py; the waits here
are bounded by a budget, nothing asserts a wall-clock time.
"""

from __future__ import annotations

import json
import threading
import time

import paho.mqtt.client as mqtt
import pytest

from sitl_bridge.toml_write import dumps
from tests.conftest import minimal_fleet
from tests.fixtures.browser import ViewServer, browser, find_chromium
from tests.fixtures.mosquitto import Mosquitto, find_mosquitto

pytestmark = pytest.mark.timeout(300)

BUDGET_S = 90.0
IMPAIRED = "F1: mesh link from L1 degraded, 40 % lost over 1 s (threshold 20 %)"
PAGE_JS = """() => {
  const cell = (v, f) => document.querySelector(
    `tr[data-vehicle="${v}"] td[data-field="${f}"]`);
  return {banner: document.getElementById('banner').innerText,
          shown: !document.getElementById('banner').hidden,
          wind: document.getElementById('wind').innerText,
          arrow: document.querySelector('#top [data-wind-arrow]')?.dataset.windArrow ?? null,
          f1_loss: cell('F1', 'loss').textContent, f1_bad: cell('F1', 'loss').className,
          f1_wind: cell('F1', 'wind').textContent, l1_loss: cell('L1', 'loss').textContent};
}"""


class Publisher(threading.Thread):
    """Three companions' telemetry at 10 Hz; ``lose`` = packets of L1 lost at F1 per 5."""

    def __init__(self, broker: Mosquitto) -> None:
        super().__init__(daemon=True)
        self.lose = 0
        self.stop = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="synthetic")
        self.client.connect(broker.host, broker.port)
        self.counts = {(rx, tx): [0, 0] for rx in ("L1", "L2", "F1") for tx in ("L1", "L2", "F1")}

    def run(self) -> None:
        self.client.loop_start()
        seq, t = 0, 0.0
        while not self.stop.is_set():
            for vid, pos in (("L1", [1, 0, 1]), ("L2", [-1, 0, 1]), ("F1", [0, 0, 1])):
                peers = {}
                for tx in ("L1", "L2", "F1"):
                    if tx == vid:
                        continue
                    c = self.counts[(vid, tx)]
                    lost = self.lose if (vid, tx) == ("F1", "L1") else 0
                    c[0], c[1] = c[0] + 5 - lost, c[1] + 5
                    peers[tx] = list(c)
                body = {"t": t, "mode": "flying", "seq": seq, "wall_time": time.time(),
                        "position": pos, "mesh": {"lost": [], "peers": peers}}  # fmt: skip
                self.client.publish(f"quadfleet/mini/{vid}/telemetry", json.dumps(body))
            seq, t = seq + 1, t + 0.1
            self.stop.wait(0.1)
        self.client.loop_stop()
        self.client.disconnect()


def wait(page, predicate, what: str) -> dict:
    deadline = time.monotonic() + BUDGET_S
    while time.monotonic() < deadline:
        s = page.evaluate(PAGE_JS)
        if predicate(s):
            return s
        page.wait_for_timeout(100)
    raise AssertionError(f"the page never showed {what}: last {page.evaluate(PAGE_JS)}")


@pytest.fixture(scope="module")
def stages(tmp_path_factory) -> dict:
    find_mosquitto()
    find_chromium()
    root = tmp_path_factory.mktemp("fleet_view_mesh")
    notes: dict = {}
    with Mosquitto(root) as broker:
        d = minimal_fleet()
        d["mqtt"] = {"url": broker.url(), "reconnect_min_s": 0.1, "reconnect_max_s": 0.5}
        config = root / "fleet.toml"
        config.write_text(dumps(d, header="test_fleet_view_mesh"))
        args = ("--mesh-loss", "20", "--mesh-window", "1", "--lost-after", "60")
        with ViewServer(str(config), *args, log=root / "view.log") as view, browser() as b:
            page = b.new_page(viewport={"width": 1500, "height": 880})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(view.url)
            page.wait_for_selector("#vehicles tbody tr")
            pub = Publisher(broker)
            pub.start()
            try:
                notes["healthy"] = wait(
                    page, lambda s: s["f1_loss"] == "L1 0% L2 0%", "F1's healthy links"
                )
                pub.lose = 2
                notes["impaired"] = wait(page, lambda s: IMPAIRED in s["banner"], "the banner")
                page.screenshot(path=str(root / "mesh-degraded.png"))
                pub.lose = 0
                notes["healed"] = wait(
                    page, lambda s: s["f1_loss"] == "L1 0% L2 0%", "the link healed"
                )
            finally:
                pub.stop.set()
                pub.join(10)
            notes["errors"] = errors
    return notes


def test_per_neighbour_loss_is_shown_and_no_wind_estimate_is_not_a_zero(stages):
    s = stages["healthy"]
    assert s["l1_loss"] == "L2 0% F1 0%" and not s["shown"], s
    assert s["wind"] == "wind: no estimate (no autopilot sends one)", s["wind"]
    assert s["f1_wind"] == "no estimate" and s["arrow"] == "none", s
    assert stages["errors"] == []


def test_an_impaired_link_raises_the_degraded_banner_and_healing_clears_it(stages):
    s = stages["impaired"]
    assert s["shown"] and s["f1_loss"] == "L1 40% L2 0%" and s["f1_bad"] == "mesh-bad", s
    assert s["banner"].count("degraded") == 1, s["banner"]  # only that link
    healed = stages["healed"]
    assert not healed["shown"] and healed["f1_bad"] == "", healed
