"""The address plan: a mesh /24 inside the namespaces, a /24 of point-to-point links in root.

Both come from 198.18.0.0/15, the block RFC 2544 (RFC 5735) reserves for benchmarking network
devices: it is never routed on the Internet and no site network is supposed to use it.

- The **mesh** subnet (default ``198.18.0.0/24``) exists only inside the run's namespaces (the
  vehicles and the hub), so it cannot clash with any network of the machine, nor with another
  run's mesh. Vehicle k is host k + 1.
- The **autopilot links** use one /24 ``198.19.<n>.0`` per run, /31 per vehicle: the root end
  of vehicle k is ``.2k+2``, the namespace end ``.2k+3``. These addresses *are* in the root
  namespace, so ``n`` is chosen free: no root address or route overlaps it (concurrent runs on
  one machine get different ``n``).
"""

from __future__ import annotations

import ipaddress
import json
from dataclasses import dataclass

from sitl_bridge.impairment.system import ImpairmentError, run

DEFAULT_MESH_SUBNET = "198.18.0.0/24"
P2P_BLOCK = ipaddress.IPv4Network("198.19.0.0/16")
MAX_P2P_VEHICLES = 126


def mesh_network(subnet: str, vehicles: int) -> ipaddress.IPv4Network:
    try:
        net = ipaddress.IPv4Network(subnet)
    except ValueError as exc:
        raise ImpairmentError(f"mesh subnet {subnet!r}: {exc}") from None
    if net.num_addresses - 2 < vehicles:
        raise ImpairmentError(f"mesh subnet {net} has no room for {vehicles} vehicles")
    if net.overlaps(P2P_BLOCK):
        raise ImpairmentError(f"mesh subnet {net} overlaps the autopilot links' {P2P_BLOCK}")
    return net


def mesh_ip(net: ipaddress.IPv4Network, k: int) -> str:
    return str(net.network_address + k + 1)


def mesh_mac(k: int) -> str:
    """Locally administered, fixed per vehicle (so neighbours can be static: no ARP)."""
    return f"02:51:46:00:{k >> 8:02x}:{k & 0xFF:02x}"


@dataclass(frozen=True)
class P2PBlock:
    """One run's /24 of autopilot links."""

    network: ipaddress.IPv4Network

    def root_ip(self, k: int) -> str:
        return str(self.network.network_address + 2 * k + 2)

    def ns_ip(self, k: int) -> str:
        return str(self.network.network_address + 2 * k + 3)


def _root_networks() -> list[ipaddress.IPv4Network]:
    """Every IPv4 address and route of the root namespace, as networks."""
    out = []
    for entry in json.loads(run(["ip", "-j", "-4", "addr", "show"]) or "[]"):
        for a in entry.get("addr_info", []):
            out.append(ipaddress.IPv4Network(f"{a['local']}/{a['prefixlen']}", strict=False))
    for table in ("main", "local"):
        for r in json.loads(run(["ip", "-j", "-4", "route", "show", "table", table]) or "[]"):
            dst = r.get("dst", "")
            if dst == "default":
                continue
            with_len = dst if "/" in dst else f"{dst}/32"
            try:
                out.append(ipaddress.IPv4Network(with_len, strict=False))
            except ValueError:
                continue
    return out


def choose_p2p_block() -> P2PBlock:
    """A 198.19.n.0/24 nothing in the root namespace uses (call under the allocation lock)."""
    used = _root_networks()
    for net in P2P_BLOCK.subnets(new_prefix=24):
        if not any(net.overlaps(u) for u in used):
            return P2PBlock(net)
    raise ImpairmentError(f"no free /24 left in {P2P_BLOCK} for the autopilot links")
