"""``[recorder]``: where and how often the flight log is written (:mod:`companion.recorder`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion.config import FleetConfig, TableReader
from companion.config.files import user_path


@dataclass(frozen=True)
class RecorderSettings:
    """``[recorder]``: where and how often the flight log is written."""

    enabled: bool = True
    """False: no flight log at all."""
    dir: Path = Path("logs")
    """Log directory (created if missing); relative paths are relative to the working
    directory. The companion's ``--log DIR`` overrides it."""
    flush_s: float = 0.5
    """Rows are written to the file at least this often (≤ 1 s: what a crash may lose)."""
    fsync: bool = True
    """fsync after each write (in the writer thread), so a power cut loses as little."""
    events: bool = True
    """Also write the ``.events.csv`` log."""
    max_pending_rows: int = 50_000
    """Rows queued in memory at most while the disk is slow; beyond, rows are dropped and
    counted rather than letting memory grow."""


def parse_recorder_section(config: FleetConfig) -> RecorderSettings:
    """Validate ``[recorder]`` (absent = defaults); one-line :class:`ConfigError`."""
    r = TableReader(config.subsystem_tables.get("recorder", {}), "recorder")
    d = RecorderSettings()
    out = RecorderSettings(
        enabled=r.boolean("enabled", d.enabled),
        dir=user_path(r, "dir", r.string("dir", str(d.dir))),
        flush_s=r.number("flush_s", d.flush_s, minimum=0.01, maximum=1.0),
        fsync=r.boolean("fsync", d.fsync),
        events=r.boolean("events", d.events),
        max_pending_rows=r.integer("max_pending_rows", d.max_pending_rows, minimum=100),
    )
    r.done()
    return out
