"""Neighbour mesh: signed UDP state exchange between the companions of a fleet.

See docs/mesh.md for the packet layout, the drop reasons, loss and recovery, the lockstep wait
and the degradation policy.
"""

from companion.mesh.degradation import (
    DegradationAction,
    DegradationDecision,
    DegradationPolicy,
    control_dependencies,
)
from companion.mesh.node import (
    LatencyStats,
    MeshEvent,
    MeshEventKind,
    MeshNode,
    MeshSnapshot,
    MeshStats,
    NeighbourStatus,
    PeerStats,
)
from companion.mesh.packet import (
    PACKET_SIZE,
    DropReason,
    HealthFlags,
    MeshPacket,
    PacketCodec,
    VehicleState,
)
from companion.mesh.settings import MeshSettings, parse_mesh_section

__all__ = [
    "PACKET_SIZE",
    "DegradationAction",
    "DegradationDecision",
    "DegradationPolicy",
    "DropReason",
    "HealthFlags",
    "LatencyStats",
    "MeshEvent",
    "MeshEventKind",
    "MeshNode",
    "MeshPacket",
    "MeshSettings",
    "MeshSnapshot",
    "MeshStats",
    "NeighbourStatus",
    "PacketCodec",
    "PeerStats",
    "VehicleState",
    "control_dependencies",
    "parse_mesh_section",
]
