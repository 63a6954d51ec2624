"""Operator bus: MQTT telemetry, retained status and validated commands (docs/operator-bus.md).

Optional by design: without an ``[mqtt]`` section there is no bus, and with one the vehicle
flies the same whether the broker is up, down or flapping.
"""

from companion.bus.bus import Backoff, BusStats, OperatorBus
from companion.bus.gate import CommandGate
from companion.bus.messages import (
    MAX_COMMAND_BYTES,
    TELEMETRY_SCHEMA,
    Command,
    CommandError,
    CommandKind,
    TelemetryError,
    Topics,
    parse_command,
    telemetry_body,
)
from companion.bus.settings import CommandAuth, MqttSettings, parse_mqtt_section
from companion.bus.signing import build_command, command_tag

__all__ = [
    "MAX_COMMAND_BYTES",
    "TELEMETRY_SCHEMA",
    "Backoff",
    "BusStats",
    "Command",
    "CommandAuth",
    "CommandError",
    "CommandGate",
    "CommandKind",
    "MqttSettings",
    "OperatorBus",
    "TelemetryError",
    "Topics",
    "build_command",
    "command_tag",
    "parse_command",
    "parse_mqtt_section",
    "telemetry_body",
]
