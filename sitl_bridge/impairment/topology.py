"""One network namespace per vehicle, joined by veths to a Linux bridge in a hub namespace.

::

    root namespace                 qf<run>-hub            qf<run>-<k> (one per vehicle)
    ──────────────                 ───────────            ─────────────────────────────
    sitl-bridge binds              br0 ── v0 ═════════════ mesh0 198.18.0.(k+1)/24
    198.19.n.(2k+2)                    ── v1 ═══ ...          tbf egress, nft loss on input
    qf<run>-<k> ═══════════════════════════════════════════ ap0 198.19.n.(2k+3)/31
                  autopilot link (unimpaired, like the drone's serial line)

Nothing of the mesh touches the root namespace; the root only gets each autopilot link's end
and its /31 route. ``with MeshTopology(...) as topo:`` always removes everything it made: on
exceptions and Ctrl-C here, and via :func:`cleanup_leftovers` after a crash (the run's lock
dies with its owner).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import subprocess
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from companion.config import FleetConfig
from companion.mesh import parse_mesh_section
from sitl_bridge.impairment import addressing, cleanup, fleetfile, names
from sitl_bridge.impairment.impair import (
    MESH_IF,
    NFT_TABLE,
    Impairment,
    nft_counters,
    nft_ruleset,
    tbf_args,
    tbf_counters,
    udp_counters,
)
from sitl_bridge.impairment.netns import inside, write_sysctl
from sitl_bridge.impairment.processes import stop_group
from sitl_bridge.impairment.system import ImpairmentError, batch, require_root_tools, run

log = logging.getLogger(__name__)
AUTOPILOT_IF = "ap0"


class MeshTopology:
    """A run's namespaces, links and impairments; a context manager that always cleans up."""

    def __init__(
        self,
        vehicles: Sequence[str],
        *,
        run_id: str | None = None,
        subnet: str = addressing.DEFAULT_MESH_SUBNET,
        impairment: Impairment | None = None,
        mesh_ports: Iterable[int] = (),
        autopilot_link: bool = True,
    ) -> None:
        """``mesh_ports``: UDP ports the loss rule applies to (empty: all UDP on the mesh)."""
        if len(vehicles) < 1 or len(set(vehicles)) != len(vehicles):
            raise ImpairmentError("a topology needs one or more distinct vehicle ids")
        if autopilot_link and len(vehicles) > addressing.MAX_P2P_VEHICLES:
            raise ImpairmentError(
                f"at most {addressing.MAX_P2P_VEHICLES} vehicles with autopilot links"
            )
        self.vehicles = tuple(vehicles)
        self.run_id = names.check_run_id(run_id) if run_id else None
        self.mesh_net = addressing.mesh_network(subnet, len(vehicles))
        self.impairment = impairment or Impairment()
        self.mesh_ports = tuple(sorted(set(mesh_ports)))
        self.autopilot_link = autopilot_link
        self.p2p: addressing.P2PBlock | None = None
        self._lock: int | None = None
        self._procs: list[subprocess.Popen] = []
        self._sockets: list[socket.socket] = []
        self._per_vehicle = dict.fromkeys(self.vehicles, self.impairment)
        self._open = False

    @classmethod
    def for_fleet(cls, config: FleetConfig, **kwargs: Any) -> MeshTopology:
        """Every vehicle of a fleet; loss applies to its mesh ports (and multicast port)."""
        ports = {v.mesh_address[1] for v in config.vehicles}
        group = parse_mesh_section(config).multicast
        if group is not None:
            ports.add(group[1])
        return cls(config.ids, mesh_ports=ports, **kwargs)

    # -- names and addresses -------------------------------------------------------------------

    def index(self, vehicle: str | int) -> int:
        if isinstance(vehicle, int):
            if not 0 <= vehicle < len(self.vehicles):
                raise ImpairmentError(f"no vehicle {vehicle} in this topology")
            return vehicle
        try:
            return self.vehicles.index(vehicle)
        except ValueError:
            raise ImpairmentError(f"vehicle {vehicle!r} is not in this topology") from None

    def _run(self) -> str:
        if self.run_id is None:
            raise ImpairmentError("the topology is not up (use `with MeshTopology(...)`)")
        return self.run_id

    def namespace(self, vehicle: str | int) -> str:
        return names.vehicle_ns(self._run(), self.index(vehicle))

    @property
    def hub(self) -> str:
        return names.hub_ns(self._run())

    @property
    def namespaces(self) -> tuple[str, ...]:
        return (*(self.namespace(k) for k in range(len(self.vehicles))), self.hub)

    @property
    def root_links(self) -> tuple[str, ...]:
        if not self.autopilot_link:
            return ()
        return tuple(names.root_link(self._run(), k) for k in range(len(self.vehicles)))

    def mesh_ip(self, vehicle: str | int) -> str:
        return addressing.mesh_ip(self.mesh_net, self.index(vehicle))

    def _p2p(self) -> addressing.P2PBlock:
        if self.p2p is None:
            raise ImpairmentError("this topology has no autopilot links (autopilot_link=False)")
        return self.p2p

    def autopilot_ip(self, vehicle: str | int) -> str:
        """The namespace end of the vehicle's autopilot link (where its companion binds)."""
        return self._p2p().ns_ip(self.index(vehicle))

    def root_ip(self, vehicle: str | int) -> str:
        """The root end of the vehicle's autopilot link (where sitl-bridge binds for it)."""
        return self._p2p().root_ip(self.index(vehicle))

    @property
    def host_address(self) -> str:
        """A root-namespace address every vehicle namespace can reach (e.g. an MQTT broker
        listening on it or on 0.0.0.0): the root end of the first vehicle's link."""
        return self.root_ip(0)

    # -- lifecycle -----------------------------------------------------------------------------

    def __enter__(self) -> MeshTopology:
        if self._open or self._lock is not None:
            raise ImpairmentError("a MeshTopology is used once")
        require_root_tools()
        try:
            with names.allocation_lock():
                self._claim()
                self._build()
        except BaseException:
            self.close()
            raise
        self._open = True
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(raise_errors=exc[0] is None)

    def _claim(self) -> None:
        if self.run_id is None:
            taken = set(cleanup.find())
            for _ in range(100):
                rid = names.new_run_id()
                if rid not in taken and not names.lock_exists(rid):
                    self.run_id = rid
                    break
        elif cleanup.find(self.run_id) or names.lock_exists(self.run_id):
            raise ImpairmentError(f"run {self.run_id!r} exists already (cleanup_leftovers?)")
        self._lock = names.claim(self._run())
        if self.autopilot_link:
            self.p2p = addressing.choose_p2p_block()

    def _build(self) -> None:
        n = len(self.vehicles)
        batch(["ip"], [f"netns add {ns}" for ns in self.namespaces])
        for ns in self.namespaces:  # no IPv6 chatter (DAD, MLD, RS) on the measured links
            for key in ("all", "default"):
                write_sysctl(ns, f"net/ipv6/conf/{key}/disable_ipv6", "1")
        hub = self.hub
        root = [f"link add br0 netns {hub} type bridge mcast_snooping 0"]
        for k in range(n):
            root.append(
                f"link add {MESH_IF} netns {self.namespace(k)} address {addressing.mesh_mac(k)} "
                f"type veth peer name v{k} netns {hub}"
            )
            if self.p2p is not None:
                link = names.root_link(self._run(), k)
                root += [
                    f"link add {link} type veth peer name {AUTOPILOT_IF} netns {self.namespace(k)}",
                    f"addr add {self.p2p.root_ip(k)}/31 dev {link}",
                    f"link set {link} up",
                ]
        batch(["ip"], root)
        ports = [f"link set v{k} master br0 up" for k in range(n)]
        batch(["ip", "-n", hub], ["link set lo up", *ports, "link set br0 up"])
        for k in range(n):
            batch(["ip", "-n", self.namespace(k)], self._vehicle_lines(k))
        for k in range(n):
            self._apply(k, self.impairment)

    def _vehicle_lines(self, k: int) -> list[str]:
        prefix = self.mesh_net.prefixlen
        lines = [
            "link set lo up",
            f"addr add {self.mesh_ip(k)}/{prefix} dev {MESH_IF}",
            f"link set {MESH_IF} up",
            f"route add 224.0.0.0/4 dev {MESH_IF}",
        ]
        lines += [
            f"neigh replace {self.mesh_ip(j)} lladdr {addressing.mesh_mac(j)} dev {MESH_IF} "
            "nud permanent"
            for j in range(len(self.vehicles))
            if j != k
        ]
        if self.p2p is not None:
            lines += [
                f"addr add {self.p2p.ns_ip(k)}/31 dev {AUTOPILOT_IF}",
                f"link set {AUTOPILOT_IF} up",
                f"route add {self.p2p.network} via {self.p2p.root_ip(k)} dev {AUTOPILOT_IF}",
            ]
        return lines

    def close(self, raise_errors: bool = False) -> None:
        """Stop processes, close sockets, delete every namespace and link of this run."""
        self._open = False
        errors = []
        for proc in self._procs:
            try:
                stop_group(proc)
            except Exception as exc:  # keep going: the namespaces must go regardless
                errors.append(f"stopping pid {proc.pid}: {exc}")
        self._procs.clear()
        for sock in self._sockets:
            sock.close()
        self._sockets.clear()
        if self.run_id is not None and self._lock is not None:
            try:
                left = cleanup.find(self.run_id).get(self.run_id)
                if left:
                    cleanup.remove(left.namespaces, left.links)
            except Exception as exc:
                errors.append(str(exc))
            names.release(self.run_id, self._lock)
            self._lock = None
        if errors:
            msg = f"teardown of run {self.run_id}: {'; '.join(errors)}"
            if raise_errors:
                raise ImpairmentError(msg)
            log.error("%s", msg)

    # -- impairments ---------------------------------------------------------------------------

    def impair(self, impairment: Impairment, vehicles: Iterable[str | int] | None = None) -> None:
        """Change loss and rate now (all vehicles, or some). Delay/jitter live in the fleet
        file (the mesh delay stage), so they apply to processes started afterwards."""
        targets = range(len(self.vehicles)) if vehicles is None else map(self.index, vehicles)
        for k in targets:
            self._apply(k, impairment)
        if vehicles is None:
            self.impairment = impairment

    def impairment_of(self, vehicle: str | int) -> Impairment:
        return self._per_vehicle[self.vehicles[self.index(vehicle)]]

    def _apply(self, k: int, impairment: Impairment) -> None:
        ns = self.namespace(k)
        run(["ip", "netns", "exec", ns, "nft", "-f", "-"], nft_ruleset(impairment, self.mesh_ports))
        args = tbf_args(impairment)
        if args is None:
            run(["tc", "-n", ns, "qdisc", "del", "dev", MESH_IF, "root"], check=False)
        else:
            run(["tc", "-n", ns, *args])
        self._per_vehicle[self.vehicles[k]] = impairment

    def link_stats(self) -> dict[str, dict[str, dict[str, int]]]:
        """Per vehicle: nft counters on reception (``loss``, ``pass``), tbf's on sending, and
        the namespace's UDP counters (``RcvbufErrors``: socket overflow, ``SndbufErrors``:
        qdisc drops)."""
        out = {}
        for k, vid in enumerate(self.vehicles):
            ns = self.namespace(k)
            nft = run(["ip", "netns", "exec", ns, "nft", "-j", "list", "table", "inet", NFT_TABLE])
            tbf = run(["tc", "-n", ns, "-s", "-j", "qdisc", "show", "dev", MESH_IF])
            with inside(ns):
                udp = udp_counters(Path("/proc/thread-self/net/snmp").read_text())
            out[vid] = {"nft": nft_counters(nft), "tbf": tbf_counters(tbf), "udp": udp}
        return out

    # -- running things inside -----------------------------------------------------------------

    def exec_args(self, vehicle: str | int, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the vehicle's namespace (``ip netns exec`` execs, same pid)."""
        return ["ip", "netns", "exec", self.namespace(vehicle), *argv]

    def popen(self, vehicle: str | int, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        """Start ``argv`` in the vehicle's namespace, in its own process group; the topology
        stops the group (SIGTERM, then SIGKILL) when it closes, whatever happened."""
        if not self._open:
            raise ImpairmentError("the topology is not up")
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(self.exec_args(vehicle, argv), **kwargs)
        self._procs.append(proc)
        return proc

    def socket(
        self, vehicle: str | int, kind: int = socket.SOCK_DGRAM, *, bind_port: int | None = None
    ) -> socket.socket:
        """A socket living in the vehicle's namespace (closed with the topology), optionally
        bound to its mesh address."""
        with inside(self.namespace(vehicle)):
            sock = socket.socket(socket.AF_INET, kind)
        self._sockets.append(sock)
        if bind_port is not None:
            sock.bind((self.mesh_ip(vehicle), bind_port))
        return sock

    # -- fleet files ---------------------------------------------------------------------------

    def derive_fleet(self, data: dict, base_dir: Path | None = None) -> dict:
        return fleetfile.derive_fleet(self, data, base_dir)

    def write_fleet_file(self, source: Path | dict, target: Path) -> Path:
        """Write the fleet file for this topology (see :mod:`sitl_bridge.impairment.fleetfile`)."""
        return fleetfile.write_fleet_file(self, source, target)

    @contextlib.contextmanager
    def inside(self, vehicle: str | int):
        """This thread in the vehicle's namespace for the block (sockets made there stay)."""
        with inside(self.namespace(vehicle)):
            yield
