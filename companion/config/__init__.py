"""Fleet configuration: one TOML file shared by every vehicle and the simulator."""

from companion.config.loader import (
    build_graph,
    build_mission,
    load_fleet_config,
    parse_fleet_config,
)
from companion.config.reader import ConfigError, TableReader
from companion.config.schema import (
    ControllerKind,
    ControllerSection,
    FleetConfig,
    NeighbourFeedforward,
    Role,
    VehicleEntry,
)

__all__ = [
    "ConfigError",
    "ControllerKind",
    "ControllerSection",
    "FleetConfig",
    "NeighbourFeedforward",
    "Role",
    "TableReader",
    "VehicleEntry",
    "build_graph",
    "build_mission",
    "load_fleet_config",
    "parse_fleet_config",
]
