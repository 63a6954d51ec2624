"""Which UDP ports each emulated autopilot uses, and a refusal when any two would collide.

PX4 SITL's convention for instance k: the API link binds 14580+k and sends to 14540+k (where the
companion or MAVSDK listens); the GCS link binds 18570+k and sends to 14550. With 40 or more
vehicles 14580+k meets 14540+k' (k' = k+40), and instance 10's companion port is QGC's 14550:
such fleets need other base ports, and the bridge says which vehicles collide instead of
failing at bind time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from companion.config import ConfigError, FleetConfig, VehicleEntry
from sitl_bridge.config import Endpoint, SitlSection

_ANY = ("0.0.0.0", "", "::")


@dataclass(frozen=True)
class VehicleEndpoints:
    """The UDP endpoints of one emulated autopilot."""

    vehicle_id: str
    """Fleet id."""
    index: int
    """PX4 instance (position in the fleet file)."""
    bind: Endpoint
    """API link's local address."""
    peer: Endpoint | None
    """API link's fixed destination (None: answer senders only)."""
    gcs_bind: Endpoint | None
    """GCS link's local address (None: no GCS link)."""
    gcs_peer: Endpoint | None
    """GCS link's destination."""


def _companion_peer(v: VehicleEntry, sitl: SitlSection) -> tuple[Endpoint | None, int | None]:
    """(where to send, port to bind instead of the default) from the vehicle's mavlink URL."""
    scheme, _, rest = v.mavlink_url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme in ("udpin", "udp"):
        return (sitl.companion_host if host in _ANY else host, int(port)), None
    if scheme == "udpout":
        return None, int(port)  # the companion sends to us there; we answer the sender
    raise ConfigError(
        f"vehicle {v.id}: mavlink {v.mavlink_url!r} is not UDP; sitl-bridge serves UDP only "
        f"(set [sitl.endpoints.{v.id}] bind/peer)"
    )


def resolve_endpoints(
    config: FleetConfig, sitl: SitlSection, served: Sequence[VehicleEntry], gcs: bool
) -> tuple[VehicleEndpoints, ...]:
    out = []
    for v in served:
        over = sitl.endpoints.get(v.id)
        if over is not None and (over.bind or over.peer or over.no_peer):
            peer = None if over.no_peer else over.peer
            bind = over.bind or (sitl.bind_host, sitl.bind_base_port + v.index)
            if peer is None and not over.no_peer:
                peer = _companion_peer(v, sitl)[0]
        else:
            peer, bind_port = _companion_peer(v, sitl)
            bind = (sitl.bind_host, bind_port or sitl.bind_base_port + v.index)
        gcs_bind = gcs_peer = None
        if gcs:
            gcs_bind = (over.gcs_bind if over and over.gcs_bind else None) or (
                sitl.bind_host,
                sitl.gcs_bind_base_port + v.index,
            )
            gcs_peer = (over.gcs_peer if over and over.gcs_peer else None) or sitl.gcs_peer
        out.append(VehicleEndpoints(v.id, v.index, bind, peer, gcs_bind, gcs_peer))
    check_collisions(config, sitl, out)
    return tuple(out)


def _local(host: str, bind_host: str) -> bool:
    return host in _ANY or host.startswith("127.") or host == "localhost" or host == bind_host


def check_collisions(
    config: FleetConfig, sitl: SitlSection, endpoints: Sequence[VehicleEndpoints]
) -> None:
    """Refuse (one line naming both owners) when two sockets of this machine share a port."""
    users: list[tuple[str, int, str]] = []
    for e in endpoints:
        users.append((e.bind[0], e.bind[1], f"vehicle {e.vehicle_id}'s bridge port"))
        if e.gcs_bind:
            users.append((e.gcs_bind[0], e.gcs_bind[1], f"vehicle {e.vehicle_id}'s GCS link port"))
    for v in config.vehicles:
        scheme, _, rest = v.mavlink_url.partition(":")
        if scheme in ("udpin", "udp"):
            host, _, port = rest.rpartition(":")
            users.append((host, int(port), f"vehicle {v.id}'s companion port ({v.mavlink_url})"))
        users.append((*v.mesh_address, f"vehicle {v.id}'s mesh port"))
    if any(e.gcs_bind for e in endpoints):
        users.append((*sitl.gcs_peer, "the ground station's port (sitl.gcs_peer)"))
    seen: dict[int, list[tuple[str, str]]] = {}
    for host, port, owner in users:
        if not _local(host, sitl.bind_host):
            continue
        for other_host, other in seen.get(port, []):
            if host == other_host or host in _ANY or other_host in _ANY:
                raise ConfigError(
                    f"UDP port {port} is used twice: {other} and {owner}; set [sitl] "
                    "bind_base_port / gcs_bind_base_port or the vehicles' mavlink URLs"
                )
        seen.setdefault(port, []).append((host, owner))
