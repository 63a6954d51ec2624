"""Kernel impairment of the mesh: namespaces, nftables loss, tbf bandwidth, the delay stage.

Real namespaces, veths, a bridge, nft tables and qdiscs; real sockets and processes. Needs root
(CI runs as root). Statistical checks use 4-sigma binomial bounds; timing bounds are loose on
purpose (a shared, loaded 2-core machine): they prove the mechanism, the benchmark measures it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from companion.config import load_fleet_config
from sitl_bridge.config import load_simulation_config
from sitl_bridge.impairment import (
    Impairment,
    ImpairmentError,
    MeshTopology,
    cleanup_leftovers,
    find,
)
from sitl_bridge.impairment.names import LOCK_DIR
from sitl_bridge.impairment.processes import running
from tests.conftest import PAPER, REPO
from tests.fixtures.netns import assert_no_leftovers, leftover_text, netns_clean  # noqa: F401

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("netns_clean")]

PORT = 15540
SO_RCVBUFFORCE = 33  # Linux; Python does not export these
SO_TIMESTAMPNS = 35


def ip(*args: str) -> str:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=True).stdout


def big_receiver(topo: MeshTopology, vehicle: str, port: int = PORT) -> socket.socket:
    """A socket in ``vehicle``'s namespace that can hold a whole test's datagrams (root may
    force the buffer), with kernel receive timestamps."""
    sock = topo.socket(vehicle, bind_port=port)
    sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 32 << 20)
    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    sock.setblocking(False)
    _await_rx_timestamps(topo, vehicle)
    return sock


def _await_rx_timestamps(topo: MeshTopology, vehicle: str) -> None:
    """The kernel turns receive stamping on lazily (a deferred static key); until then a
    datagram is stamped when read, not when it arrived. Wait until a probe on the namespace's
    loopback is stamped on arrival."""
    probe = topo.socket(vehicle)
    probe.bind(("127.0.0.1", 0))
    probe.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        probe.sendto(b"probe", probe.getsockname())
        time.sleep(0.02)
        _, anc, _, _ = probe.recvmsg(64, 64)
        sec, ns = next((struct.unpack("qq", d[:16]) for _, t, d in anc if t == SO_TIMESTAMPNS))
        if time.time() - (sec + ns / 1e9) > 0.01:  # stamped on arrival, 20 ms before the read
            return
    raise AssertionError("kernel receive timestamps never turned on")


def drain(sock: socket.socket, quiet_s: float = 0.3) -> list[tuple[int, bytes]]:
    """(kernel receive time ns, payload) of everything queued, until ``quiet_s`` of silence."""
    out = []
    last = time.monotonic()
    while time.monotonic() - last < quiet_s:
        try:
            data, anc, _, _ = sock.recvmsg(2048, 64)
        except BlockingIOError:
            time.sleep(0.005)
            continue
        stamp = next(
            (struct.unpack("qq", d[:16]) for lvl, t, d in anc if t == SO_TIMESTAMPNS), (0, 0)
        )
        out.append((stamp[0] * 1_000_000_000 + stamp[1], data))
        last = time.monotonic()
    return out


def blast(sock: socket.socket, dest: tuple[str, int], count: int, size: int = 100) -> None:
    for k in range(count):
        sock.sendto(struct.pack("!I", k).ljust(size, b"\0"), dest)
        if k % 200 == 199:
            time.sleep(0.002)


# -- topology --------------------------------------------------------------------------------


def test_topology_comes_up_and_leaves_nothing() -> None:
    with MeshTopology(["A", "B", "C"], mesh_ports=[PORT]) as topo:
        rid = topo.run_id
        listed = ip("netns", "list")
        for ns in topo.namespaces:
            assert ns in listed
        links = ip("-o", "link", "show")
        assert all(link in links for link in topo.root_links)
        ports = json.loads(ip("-n", topo.hub, "-j", "link", "show", "master", "br0"))
        assert sorted(p["ifname"] for p in ports) == ["v0", "v1", "v2"]
        addrs = json.loads(ip("-n", topo.namespace("B"), "-j", "-4", "addr", "show"))
        local = {a["local"] for e in addrs for a in e["addr_info"]}
        assert local == {"127.0.0.1", topo.mesh_ip("B"), topo.autopilot_ip("B")}
        assert topo.mesh_ip("B") == "198.18.0.2"
        # The autopilot link: a companion binds the namespace end, sitl-bridge the root end.
        companion = topo.socket("B")
        companion.bind((topo.autopilot_ip("B"), 14541))
        companion.settimeout(5.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bridge:
            bridge.bind((topo.root_ip("B"), 0))
            bridge.settimeout(5.0)
            bridge.sendto(b"heartbeat", (topo.autopilot_ip("B"), 14541))
            data, peer = companion.recvfrom(64)
            assert (data, peer) == (b"heartbeat", bridge.getsockname())
            companion.sendto(b"setpoint", peer)
            assert bridge.recv(64) == b"setpoint"
        # Every namespace reaches the host address (e.g. an MQTT broker in the root).
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as broker:
            broker.bind((topo.host_address, 0))
            broker.settimeout(5.0)
            topo.socket("C").sendto(b"mqtt", broker.getsockname())
            assert broker.recv(64) == b"mqtt"
        # The mesh subnet exists only inside the run's namespaces.
        assert "198.18." not in ip("-4", "addr", "show") + ip("-4", "route", "show")
        assert (LOCK_DIR / f"{rid}.lock").exists()
    assert_no_leftovers(rid)
    assert not (LOCK_DIR / f"{rid}.lock").exists()


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_teardown_on_exception_and_ctrl_c(error: type[BaseException]) -> None:
    topo = MeshTopology(["A", "B"], impairment=Impairment(loss_pct=10, kbit=500))
    with pytest.raises(error), topo:
        proc = topo.popen("A", ["sleep", "600"])
        topo.socket("B", bind_port=PORT)
        assert leftover_text(topo.run_id)
        raise error("boom")
    assert proc.poll() is not None
    assert_no_leftovers(topo.run_id)


def test_one_line_error_for_bad_requests() -> None:
    with pytest.raises(ImpairmentError, match="overlaps the autopilot links"):
        MeshTopology(["A", "B"], subnet="198.19.0.0/24")
    with pytest.raises(ImpairmentError, match="run id"):
        MeshTopology(["A"], run_id="NOT-OK")
    with pytest.raises(ImpairmentError, match="loss must be 0-100"):
        Impairment(loss_pct=120)


def test_cleanup_after_a_crashed_owner() -> None:
    code = (
        "import sys, time\n"
        "from sitl_bridge.impairment import MeshTopology\n"
        "topo = MeshTopology(['A', 'B']).__enter__()\n"
        "p = topo.popen('A', ['sleep', '600'])\n"
        "print(topo.run_id, p.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    owner = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    try:
        rid, orphan = owner.stdout.readline().split()
        with MeshTopology(["X"]) as live:  # someone else's run, up while we clean
            assert find(rid), "the owner should have built its topology"
            os.kill(owner.pid, signal.SIGKILL)
            owner.wait(timeout=10)
            assert find(rid) and Path(f"/proc/{orphan}").exists()  # the crash left all this
            removed = cleanup_leftovers()
            assert f"qf{rid}-0" in removed and f"qf{rid}-hub" in removed
            assert_no_leftovers(rid)
            assert not running(int(orphan))
            assert not (LOCK_DIR / f"{rid}.lock").exists()
            assert find(live.run_id), "a live run must survive another run's cleanup"
        assert_no_leftovers(live.run_id)
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()


# -- loss (nftables) -------------------------------------------------------------------------


def test_loss_30_percent_is_binomial_and_0_percent_loses_nothing() -> None:
    n = 6000
    with MeshTopology(["A", "B"], impairment=Impairment(loss_pct=30), mesh_ports=[PORT]) as topo:
        rx = big_receiver(topo, "B")
        tx = topo.socket("A")
        blast(tx, (topo.mesh_ip("B"), PORT), n)
        got = drain(rx)
        stats = topo.link_stats()["B"]
        measured = 1.0 - len(got) / n
        sigma = math.sqrt(0.3 * 0.7 / n)
        assert abs(measured - 0.3) < 4 * sigma, f"{measured:.4f} vs 0.30 ± {4 * sigma:.4f}"
        assert stats["nft"]["loss"] + len(got) == n  # every missing datagram is nft's
        assert stats["nft"]["pass"] == len(got)
        assert stats["udp"]["RcvbufErrors"] == 0
        # Loss is on the mesh port only: other UDP on the mesh link passes untouched.
        side = topo.socket("B", bind_port=PORT + 1)
        side.settimeout(0.5)
        for k in range(200):
            tx.sendto(b"%d" % k, (topo.mesh_ip("B"), PORT + 1))
        assert sum(1 for _ in iter_recv(side)) == 200

        topo.impair(Impairment(loss_pct=0))
        blast(tx, (topo.mesh_ip("B"), PORT), n)
        got = drain(rx)
        assert len(got) == n
        assert sorted(struct.unpack("!I", d[:4])[0] for _, d in got) == list(range(n))
        assert topo.link_stats()["B"]["nft"] == {"loss": 0, "pass": n}


def iter_recv(sock: socket.socket):
    while True:
        try:
            yield sock.recv(64)
        except TimeoutError:
            return


# -- bandwidth (tc tbf) ----------------------------------------------------------------------


def test_tbf_caps_throughput_and_queues() -> None:
    kbit, queue_ms, frame = 400.0, 100.0, 500  # 50 000 B/s: 100 frames/s of 500 B
    payload = frame - 42  # UDP 8 + IPv4 20 + Ethernet 14
    imp = Impairment(kbit=kbit, queue_ms=queue_ms)
    with MeshTopology(["A", "B"], impairment=imp, mesh_ports=[PORT]) as topo:
        rx = big_receiver(topo, "B")
        tx = topo.socket("A")
        dest = (topo.mesh_ip("B"), PORT)
        start = time.monotonic()
        sent = 0
        while (elapsed := time.monotonic() - start) < 3.0:  # 200 frames/s: twice the rate
            while sent < elapsed * 200:
                tx.sendto(struct.pack("!Iq", sent, time.time_ns()).ljust(payload, b"\0"), dest)
                sent += 1
            time.sleep(0.005)
        got = drain(rx, quiet_s=0.5)
        tbf = topo.link_stats()["A"]["tbf"]
    rx_s = [t / 1e9 for t, _ in got]
    delay_ms = [(t - struct.unpack("!Iq", d[:12])[1]) / 1e6 for t, d in got]
    window = [t for t in rx_s if t >= rx_s[0] + 1.0]  # steady state: bucket long empty
    assert len(window) > 100, (sent, len(got), rx_s[:3], rx_s[-3:], tbf)
    rate = (len(window) - 1) * frame / (window[-1] - window[0])
    expected = kbit * 1000 / 8
    assert abs(rate - expected) < 0.08 * expected, f"{rate:.0f} B/s vs {expected:.0f}"
    assert tbf["dropped"] > 0.3 * sent and tbf["dropped"] + len(got) == sent
    full = imp.max_queue_delay_ms  # limit / rate: 132 ms
    assert max(delay_ms[:3]) < 20.0, delay_ms[:3]  # the full bucket lets the first burst pass
    late = sorted(delay_ms[-50:])
    assert 0.75 * full < late[len(late) // 2] < full + 30.0, (late[len(late) // 2], full)


# -- the standalone mesh test and the delay stage --------------------------------------------


def meshbench(out: Path, *args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "sitl_bridge.impairment.meshbench", "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "meshbench.json").read_text())
    assert_no_leftovers(summary["config"]["run_id"])
    return summary


def test_two_namespaces_exchange_mesh_packets(tmp_path: Path) -> None:
    s = meshbench(tmp_path, "--vehicles", "2", "--seconds", "2.5", "--warmup", "0.5")
    assert s["loss"]["measured"] == 0.0 and s["loss"]["received"] == s["loss"]["copies_sent"]
    assert s["loss"]["copies_sent"] >= 2 * 100
    assert all(v["received"] >= 100 for v in s["vehicles"].values())
    assert s["latency_ms"]["p50"] < 10.0  # no impairment: a fraction of a millisecond idle
    fleet = load_fleet_config(tmp_path / "fleet.toml")
    assert [v.mesh_address[0] for v in fleet.vehicles] == ["198.18.0.1", "198.18.0.2"]


def test_delay_stage_adds_d_plus_minus_j(tmp_path: Path) -> None:
    d, j = 20.0, 10.0
    s = meshbench(
        tmp_path, "--vehicles", "2", "--seconds", "3", "--warmup", "0.5",
        "--delay-ms", f"{d}", "--jitter-ms", f"{j}", "--seed", "7",
    )  # fmt: skip
    lat = s["latency_ms"]
    assert lat["count"] >= 150
    assert lat["min"] >= d - j - 0.5  # a timer never fires early
    assert d - 2.0 < lat["p50"] < d + 8.0  # uniform around D, plus scheduling
    assert lat["p99"] - lat["min"] > 1.2 * j  # the jitter is there (width 2J)
    assert lat["max"] < d + j + 50.0  # loaded-box slack
    assert s["loss"]["measured"] == 0.0
    assert tomllib.loads((tmp_path / "fleet.toml").read_text())["mesh"]["jitter_ms"] == j


def test_meshbench_four_vehicles_under_loss(tmp_path: Path) -> None:
    s = meshbench(
        tmp_path, "--vehicles", "4", "--rate", "50", "--seconds", "4", "--warmup", "1",
        "--loss", "30",
    )  # fmt: skip
    loss, drops = s["loss"], s["drops"]
    assert loss["copies_sent"] >= 4 * 3 * 50 * 3.5
    assert abs(loss["measured"] - 0.3) < 4 * loss["sigma"] + 0.005, loss
    assert abs(drops["unexplained"]) <= 0.01 * loss["copies_sent"], drops
    assert drops["nft_loss"] > 0 and drops["tbf_tail_drop"] == 0
    assert s["packets_per_s"] == pytest.approx(4 * 3 * 50 * 0.7, rel=0.2)
    for key in ("p50", "p99", "max"):
        assert 0.0 < s["latency_ms"][key] < 200.0
    assert set(s["vehicles"]) == {"L1", "F1", "F2", "F3"}
    assert all((tmp_path / "vehicles" / f"{v}.json").exists() for v in s["vehicles"])


# -- the derived fleet file ------------------------------------------------------------------


def test_fleet_file_for_namespaces_keeps_keys(tmp_path: Path) -> None:
    source = load_fleet_config(PAPER)
    imp = Impairment(loss_pct=10, delay_ms=20, jitter_ms=10, seed=3)
    with MeshTopology.for_fleet(source, impairment=imp) as topo:
        target = topo.write_fleet_file(PAPER, tmp_path / "fleet.toml")
        derived = load_fleet_config(target)
        sitl = load_simulation_config(derived).sitl
        for old, new in zip(source.vehicles, derived.vehicles, strict=True):
            assert new.mesh_address == (topo.mesh_ip(old.id), old.mesh_address[1])
            port = old.mavlink_url.rpartition(":")[2]
            assert new.mavlink_url == f"udpin:{topo.autopilot_ip(old.id)}:{port}"
            assert sitl.endpoints[old.id].bind == (topo.root_ip(old.id), 14580 + old.index)
        raw_old = tomllib.loads(PAPER.read_text())
        raw_new = tomllib.loads(target.read_text())
        for key in raw_old.keys() - {"vehicles", "mesh", "sitl"}:
            assert raw_new[key] == raw_old[key], key
        assert raw_new["mesh"] == {
            **raw_old.get("mesh", {}), "delay_ms": 20.0, "jitter_ms": 10.0, "seed": 3,
        }  # fmt: skip
        with pytest.raises(ImpairmentError, match="not UDP"):
            topo.derive_fleet(
                {**raw_old, "vehicles": [
                    {**raw_old["vehicles"][0], "mavlink": "serial:/dev/ttyAMA0:921600"},
                    *raw_old["vehicles"][1:],
                ]},
            )  # fmt: skip
