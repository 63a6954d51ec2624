"""``fleet sitl``: the whole fleet as real processes, one module per concern.

``run`` (the run's state, the bottom), ``start`` (refusals, the effective fleet file, ports),
``processes`` (start, watch, tear down), ``watch`` (progress and stalls), ``netns`` (``--netns``:
companions in namespaces over an impaired mesh), ``px4`` (``--autopilot px4``), ``score`` (the
ground truth scored like ``fleet sim``), ``cli`` (the command line). Callers import these names
from here; each is imported on first use (PEP 562), so that ``fleet``'s argument parser, which
imports ``sitl.cli``, does not pay for the process, namespace and mesh modules every command.
"""

from __future__ import annotations

import importlib

_HOME = {
    "run_processes": "processes",
    "teardown": "processes",
    "EXIT_OK": "run",
    "EXIT_PROCESS": "run",
    "EXIT_SAFETY": "run",
    "Child": "run",
    "SitlError": "run",
    "SitlOptions": "run",
    "SitlRun": "run",
    "effective_config": "start",
    "fleet_ports": "start",
    "mission_offset_s": "start",
    "ports_in_use": "start",
    "start_run": "start",
}
"""Each public name and the module of this package that defines it."""

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value
