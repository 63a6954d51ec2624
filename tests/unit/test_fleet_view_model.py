"""The view's state model without a broker or a browser: geometry, payload checks, lost
vehicles, banners, command acks, and the replay's frames."""

from __future__ import annotations

import json

import pytest

from sitl_bridge.fleet.view.geometry import closest_pair, convex_hull
from sitl_bridge.fleet.view.meshloss import LinkRules
from sitl_bridge.fleet.view.model import FleetInfo, LiveFleet
from sitl_bridge.fleet.view.replay import load_run
from sitl_bridge.fleet.view.wire import WireError, parse_ack, parse_telemetry

INFO = FleetInfo(
    "mini",
    ("L1", "L2", "L3", "F1"),
    {"L1": "leader", "L2": "leader", "L3": "leader", "F1": "follower"},
    0.3,
)


def tm(t: float, pos, **extra) -> bytes:
    return json.dumps({"t": t, "mode": "flying", "position": pos, **extra}).encode()


def test_hull_drops_inner_and_collinear_points():
    pts = [(0, 0), (2, 0), (1, 0), (2, 2), (0, 2), (1, 1), (0, 2)]
    assert convex_hull(pts) == [(0, 0), (2, 0), (2, 2), (0, 2)]
    assert convex_hull([(1, 1)]) == [(1, 1)]


def test_closest_pair_is_the_nearest_in_3d():
    a, b, d = closest_pair({"A": (0, 0, 0), "B": (0, 0, 1), "C": (0.5, 0, 0.1)})
    assert {a, b} == {"A", "C"} and d == pytest.approx((0.25 + 0.01) ** 0.5)
    assert closest_pair({"A": (0, 0, 0)}) is None


@pytest.mark.parametrize(
    "payload, needle",
    [
        (b'{"mode": "x"}', "t: missing"),
        (b'{"t": Infinity}', "not JSON"),
        (b'{"t": 1, "velocity": [1, 2, 3, 4]}', "velocity: expected 3"),
        (b'{"t": true}', "expected a number"),
        (b'{"t": 1, "mode": 5}', "mode: expected a string"),
        (b"\x80", "UTF-8"),
        (b"7", "JSON object"),
    ],
)
def test_malformed_telemetry_is_one_line(payload, needle):
    with pytest.raises(WireError, match=needle) as info:
        parse_telemetry(payload)
    assert "\n" not in str(info.value)


def test_free_form_parts_never_raise_and_are_bounded():
    body = parse_telemetry(
        tm(1.0, [0, 0, 1], link={"armed": "yes", "received": "many"},
           mesh={"lost": ["L1", 3], "ages": {"L1": 0.02, "L2": "old"}}, errors=["a\nb"] * 100)
    )  # fmt: skip
    assert body["link"]["armed"] is None and body["link"]["received"] is None
    assert body["mesh"] == {"lost": ["L1"], "ages": {"L1": 0.02}}
    assert len(body["errors"]) == 64 and body["errors"][0] == "a b"
    with pytest.raises(WireError):
        parse_ack(b'{"id": true, "ok": true}')


def test_a_vehicle_is_lost_when_its_will_arrives_or_it_falls_silent():
    f = LiveFleet(INFO, lost_after_s=2.0)
    for vid, x in (("L1", 1.0), ("L2", -1.0), ("L3", 0.0), ("F1", 2.0)):
        assert f.on_message(f"quadfleet/mini/{vid}/telemetry", tm(1.0, [x, x, 1.0]), 100.0)
    assert f.snapshot(101.0)["banners"] == []
    f.on_message("quadfleet/mini/L3/status", b'{"status": "offline", "clean": false}', 101.0)
    f.on_message("quadfleet/mini/L2/status", b'{"status": "offline", "clean": true}', 101.0)
    snap = f.snapshot(101.5)
    assert [b["text"] for b in snap["banners"]] == ["L3 lost (offline)"]
    assert snap["vehicles"]["L2"]["lost"] is False  # a clean exit is not a loss
    later = f.snapshot(102.5)  # L1 and F1 silent 2.5 s
    assert {b["vehicle"] for b in later["banners"]} == {"L1", "F1", "L3"}
    assert later["hull"] == [[-1.0, -1.0]]  # lost vehicles are not drawn into the hull


def test_a_pair_below_the_safety_distance_and_a_lost_mesh_link_raise_banners():
    f = LiveFleet(INFO)
    f.on_message("quadfleet/mini/L1/telemetry", tm(1.0, [0.0, 0.0, 1.0]), 0.0)
    f.on_message("quadfleet/mini/L2/telemetry", tm(1.0, [2.0, 0.0, 1.0]), 0.0)
    f.on_message("quadfleet/mini/L3/telemetry", tm(1.0, [1.0, 2.0, 1.0]), 0.0)
    f.on_message(
        "quadfleet/mini/F1/telemetry", tm(1.0, [0.1, 0.1, 1.0], mesh={"lost": ["L2"]}), 0.0
    )
    snap = f.snapshot(0.5)
    assert snap["closest"]["below"] is True and {snap["closest"]["a"], snap["closest"]["b"]} == {
        "F1",
        "L1",
    }
    kinds = [b["kind"] for b in snap["banners"]]
    assert kinds == ["separation", "mesh"], snap["banners"]
    assert sorted(map(tuple, snap["hull"])) == [
        (
            0.0,
            0.0,
        ),
        (1.0, 2.0),
        (2.0, 0.0),
    ]


def test_acks_are_matched_to_the_command_and_silent_vehicles_shown():
    f = LiveFleet(INFO)
    f.on_message("quadfleet/mini/F1/ack", b'{"id": "op-1", "ok": true, "command": "hold"}', 0.0)
    f.note_sent("op-1", "hold", None, 0.0)  # the ack came before the note: kept
    f.on_message(
        "quadfleet/mini/L1/ack", b'{"id": "op-1", "ok": false, "error": "not flying yet"}', 0.1
    )
    f.note_finished("op-1", {})
    (c,) = f.snapshot(1.0)["commands"]
    assert c["acks"] == {"F1": "ok", "L1": "refused: not flying yet"}
    assert c["silent"] == ["L2", "L3"] and c["done"] is True


def test_replay_frames_are_the_rows_at_or_before_the_time(tmp_path):
    (tmp_path / "states.csv").write_text(
        "t,vehicle,x,y,z,role,safety_intervened,wind_x,wind_y,wind_z\n"
        "0.0,L1,0,0,0,leader,0,1,0,0\n0.0,F1,1,0,0,follower,1,3,0,0\n"
        "0.5,L1,0,0,1,leader,0,1,0,0\n0.5,F1,1,0,1,follower,1,3,0,0\n"
    )
    (tmp_path / "metrics.json").write_text('{"safety_distance_m": 0.5}')
    replay = load_run(tmp_path)
    assert replay.info.safety_distance_m == 0.5 and replay.info.roles["L1"] == "leader"
    frame = replay.frame(0.49)
    assert frame["vehicles"]["L1"]["position"] == [0.0, 0.0, 0.0]
    assert frame["vehicles"]["F1"]["safety_interventions"] == 1
    wind = frame["wind"]
    assert wind["velocity"] == [2, 0, 0] and wind["source"] == "truth" and wind["speed"] == 2
    assert wind["toward_deg"] == pytest.approx(90.0) and wind["from_deg"] == pytest.approx(270.0)
    late = replay.frame(99.0)
    assert late["t"] == 0.5 and late["vehicles"]["F1"]["safety_interventions"] == 2
    assert late["vehicles"]["L1"]["position"] == [0.0, 0.0, 1.0]


async def test_the_incoming_queue_keeps_one_telemetry_per_vehicle_and_every_status():
    import aiomqtt

    from sitl_bridge.fleet.view.live import LatestTelemetryQueue

    def msg(topic: str, payload: bytes) -> aiomqtt.Message:
        return aiomqtt.Message(topic, payload, 0, False, 0, None)

    q = LatestTelemetryQueue()
    sent = [
        ("quadfleet/m/L1/telemetry", b"1"),
        ("quadfleet/m/L1/status", b"s1"),
        ("quadfleet/m/F1/telemetry", b"a"),
        ("quadfleet/m/L1/telemetry", b"2"),
        ("quadfleet/m/L1/status", b"s2"),
        ("quadfleet/m/L1/telemetry", b"3"),
    ]
    for topic, payload in sent:
        q.put_nowait(msg(topic, payload))
    got = []
    while not q.empty():
        got.append((await q.get()).payload)
    assert got == [b"3", b"s1", b"a", b"s2"] and q.superseded == 2


def test_the_fleet_wind_is_the_mean_estimate_and_none_is_no_estimate_not_zero():
    f = LiveFleet(INFO)
    f.on_message("quadfleet/mini/L1/telemetry", tm(1.0, [0.0, 0.0, 1.0]), 0.0)
    snap = f.snapshot(0.1)
    assert snap["wind"] is None and snap["vehicles"]["L1"]["wind"] is None  # PX4 sends none
    west = {"velocity": [1.0, 1.0, 0.0], "age_s": 0.1}  # toward north-east
    f.on_message("quadfleet/mini/L1/telemetry", tm(1.1, [0.0, 0.0, 1.0], wind=west), 0.2)
    east = {"velocity": [2.0, 2.0, 0.0], "age_s": 0.1}
    f.on_message("quadfleet/mini/L2/telemetry", tm(1.1, [2.0, 0.0, 1.0], wind=east), 0.2)
    w = f.snapshot(0.3)["wind"]
    assert w["velocity"] == [1.5, 1.5, 0.0] and w["vehicles"] == 2 and w["source"] == "estimate"
    assert w["speed"] == pytest.approx(2.1213, abs=1e-4)
    assert w["toward_deg"] == pytest.approx(45.0) and w["from_deg"] == pytest.approx(225.0)
    stale = {"velocity": [9.0, 0.0, 0.0], "age_s": 6.0, "behind_s": 5.9}  # PX4 stopped it
    f.on_message("quadfleet/mini/L2/telemetry", tm(1.2, [2.0, 0.0, 1.0], wind=stale), 0.4)
    assert f.snapshot(0.5)["wind"]["velocity"] == [1.0, 1.0, 0.0]
    paused = {"velocity": [3.0, 3.0, 0.0], "age_s": 9.0, "behind_s": 0.1}  # a lockstep pause
    f.on_message("quadfleet/mini/L2/telemetry", tm(1.2, [2.0, 0.0, 1.0], wind=paused), 0.6)
    assert f.snapshot(0.7)["wind"]["velocity"] == [2.0, 2.0, 0.0]
    for bad, needle in (("calm", "wind: expected an object"), ({"velocity": [1]}, "wind.veloc")):
        with pytest.raises(WireError, match=needle):
            parse_telemetry(tm(1.0, [0, 0, 0], wind=bad))


def test_a_mesh_link_losing_more_than_the_threshold_over_the_window_raises_its_banner():
    rules = LinkRules(threshold=0.2, window_s=2.0, min_expected=20)
    f = LiveFleet(INFO, links=rules)

    def send(now, received, expected):
        peers = {"L1": [received, expected], "L2": [expected, expected], "bogus": [1, "x"]}
        f.on_message(
            "quadfleet/mini/F1/telemetry", tm(now, [0, 0, 1.0], mesh={"peers": peers}), now
        )

    r = e = 0
    for k in range(30):  # 3 s at 10 Hz, 5 packets per message, none lost
        r, e = r + 5, e + 5
        send(0.1 * k, r, e)
    links = f.snapshot(3.0)["vehicles"]["F1"]["mesh_links"]
    assert links["L1"][0] == 0.0 and links["L2"][3] is False
    assert "bogus" not in links and not [b for b in f.snapshot(3.0)["banners"]]
    for k in range(30, 60):  # then L1 -> F1 loses 2 of every 5
        r, e = r + 3, e + 5
        send(0.1 * k, r, e)
    snap = f.snapshot(6.0)
    loss, total, expected, degraded = snap["vehicles"]["F1"]["mesh_links"]["L1"]
    assert loss == pytest.approx(0.4) and degraded is True
    assert total == pytest.approx(60 / 300) and expected == 100
    (banner,) = [b for b in snap["banners"] if b["kind"] == "mesh_link"]
    assert banner["text"] == ("F1: mesh link from L1 degraded, 40 % lost over 2 s (threshold 20 %)")
    for k in range(60, 90):  # healed: the window forgets
        r, e = r + 5, e + 5
        send(0.1 * k, r, e)
    assert f.snapshot(9.0)["vehicles"]["F1"]["mesh_links"]["L1"][0] == 0.0
    assert not [b for b in f.snapshot(9.0)["banners"] if b["kind"] == "mesh_link"]
    send(9.0, 3, 3)  # L1's companion restarted: its counts begin again, no verdict yet
    assert f.snapshot(9.0)["vehicles"]["F1"]["mesh_links"]["L1"][0] is None
