"""Where the fleet file's mission clock sits on the bridge's clock, so the world keeps its schedule.

``[wind] start_s`` is mission time, as in ``fleet sim``. The bridge steps its own clock from 0,
and mission time 0 is wherever the companions put it: ``start_at_s`` on the autopilot clock, or
a time they agree over the mesh (``start = "fleet"``) that no autopilot is told. Counting the
wind from bridge time 0 started the paper's gusts 5 s early in lockstep and 9-10 s early in real
time, so the two clocks met different gusts at the same mission time.

``fleet sitl`` reads the agreed start from the companions and tells its bridge on stdin, one line
``mission-zero SECONDS`` (bridge time). Until then the wind waits (calm). A bridge started by
hand with ``start = "fleet"`` counts from bridge time 0 and says so.
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys

from companion.config import ConfigError, FleetConfig
from companion.settings import StartRule, parse_link_section

log = logging.getLogger("sitl_bridge")

STDIN = "stdin"
"""``--mission-zero stdin``: wait for the harness's line."""

_PREFIX = "mission-zero "


def default_mission_zero(config: FleetConfig) -> float:
    """Bridge time of mission time 0 as far as the fleet file says (0 when agreed at run time)."""
    link = parse_link_section(config)
    if link.start is StartRule.AUTOPILOT_CLOCK:
        return link.start_at_s
    return 0.0


def parse_mission_zero(text: str) -> float | str:
    """``--mission-zero``'s value: bridge seconds (finite, >= 0) or ``stdin``."""
    if text == STDIN:
        return STDIN
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError(f"--mission-zero: want seconds >= 0 or 'stdin', got {text!r}")
    return value


def parse_line(line: str) -> float:
    """One harness line -> bridge seconds; ValueError (one line) for anything else."""
    text = line.strip()
    if not text.startswith(_PREFIX):
        raise ValueError(f"unknown control line {text[:60]!r}")
    value = float(text[len(_PREFIX) :])  # ValueError for junk
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"mission zero must be finite and >= 0, got {value!r}")
    return value


def format_line(bridge_s: float) -> str:
    return f"{_PREFIX}{bridge_s!r}\n"


async def follow_stdin(set_zero) -> None:
    """Read harness lines from stdin until EOF; ``set_zero(bridge_s)`` for each valid one."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=4096)
    try:
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    except (OSError, ValueError) as exc:  # stdin closed or not a pipe: nobody will tell
        log.warning("mission zero: cannot read stdin (%s); the wind stays calm", exc)
        return
    while True:
        try:
            line = await reader.readline()
        except (ValueError, asyncio.LimitOverrunError):
            log.warning("mission zero: control line too long, ignored")
            continue
        if not line:
            return
        try:
            set_zero(parse_line(line.decode(errors="replace")))
        except ValueError as exc:
            log.warning("mission zero: %s", exc)
