"""Real kernel impairment of the mesh: a namespace per vehicle, nftables loss, tbf bandwidth.

Delay and jitter are the mesh's own seeded delay stage (this kernel has no netem). See
docs/impairment.md for the topology, which mechanism provides which impairment, and figures.
"""

from sitl_bridge.impairment.cleanup import cleanup_leftovers, find
from sitl_bridge.impairment.impair import Impairment
from sitl_bridge.impairment.system import ImpairmentError
from sitl_bridge.impairment.topology import MeshTopology

__all__ = ["Impairment", "ImpairmentError", "MeshTopology", "cleanup_leftovers", "find"]
