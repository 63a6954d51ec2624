"""``fleet sitl``: the whole fleet as real processes, one module per concern.

``run`` (the run's state, the bottom), ``start`` (refusals, the effective fleet file, ports),
``processes`` (start, watch, tear down), ``watch`` (progress and stalls), ``netns`` (``--netns``:
companions in namespaces over an impaired mesh), ``px4`` (``--autopilot px4``), ``score`` (the
ground truth scored like ``fleet sim``), ``cli`` (the command line). Callers import these names
from here.
"""

from sitl_bridge.fleet.sitl.processes import run_processes, teardown
from sitl_bridge.fleet.sitl.run import (
    EXIT_OK,
    EXIT_PROCESS,
    EXIT_SAFETY,
    Child,
    SitlError,
    SitlOptions,
    SitlRun,
)
from sitl_bridge.fleet.sitl.start import (
    effective_config,
    fleet_ports,
    mission_offset_s,
    ports_in_use,
    start_run,
)

__all__ = [
    "EXIT_OK",
    "EXIT_PROCESS",
    "EXIT_SAFETY",
    "Child",
    "SitlError",
    "SitlOptions",
    "SitlRun",
    "effective_config",
    "fleet_ports",
    "mission_offset_s",
    "ports_in_use",
    "run_processes",
    "start_run",
    "teardown",
]
