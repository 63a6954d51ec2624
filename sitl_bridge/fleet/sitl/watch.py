"""The live progress of a ``fleet sitl`` run: phase, vehicles up, worst error, sim time.

Read from the tails of the ground truth (``states.csv``, the bridge's or PX4's) and of each
companion's flight log, cheaply, every 0.2 s while the fleet flies.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_bridge.fleet.sitl.run import SitlRun


def tail_lines(path: Path, size: int = 8192) -> list[str]:
    """Complete lines at the end of a file that another process appends to (cheap)."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            end = fh.tell()
            fh.seek(max(0, end - size))
            data = fh.read()
    except OSError:
        return []
    lines = data.decode(errors="replace").split("\n")
    if end > size:
        lines = lines[1:]  # the first one is cut
    return [line for line in lines[:-1] if line]  # the last one is unterminated (or empty)


class Watch:
    """The periodic progress line: phase, vehicles up, live errors, from the tails of the
    bridge's ground truth and of each companion's flight log (companion/recorder.py)."""

    def __init__(self, run: SitlRun, truth: Path, offset: float) -> None:
        from companion.control.mission import Takeoff
        from companion.recorder import STEP_COLUMNS

        self.run, self.truth, self.offset = run, truth, offset
        self.header: list[str] | None = None
        mission = run.config.mission
        self.takeoff_end = max(
            (s.start_s + s.duration_s for s in mission.segments if isinstance(s, Takeoff)),
            default=0.0,
        )
        self.err = [STEP_COLUMNS.index(k) for k in ("t", "ex", "ey", "ez")]
        self.flight_logs: dict[str, Path] = {}

    def sample(self) -> tuple[float, dict[str, dict[str, str]]] | None:
        """(bridge time, row per vehicle) of the newest sample that holds every vehicle."""
        if self.header is None:
            with contextlib.suppress(OSError), self.truth.open() as fh:
                first = fh.readline()
                if first.endswith("\n"):
                    self.header = first.strip().split(",")
            if self.header is None:
                return None
        rows: dict[str, dict[str, dict[str, str]]] = {}
        for line in tail_lines(self.truth):
            fields = line.split(",")
            if len(fields) != len(self.header) or fields[0] == "t":
                continue
            row = dict(zip(self.header, fields, strict=True))
            rows.setdefault(row["t"], {})[row["vehicle"]] = row
        ids = self.run.config.ids
        for t in sorted(rows, key=float, reverse=True):
            if all(v in rows[t] for v in ids):
                return float(t), rows[t]
        return None

    def phase(self, t_bridge: float, rows: dict[str, dict[str, str]]) -> tuple[str, int]:
        up = sum(r.get("armed") == "1" and r.get("landed") == "0" for r in rows.values())
        armed = sum(r.get("armed") == "1" for r in rows.values())
        t = t_bridge - self.offset
        if t_bridge <= 0.0 and self.run.options.lockstep:
            return "waiting for links", up  # the lockstep clock waits for every companion
        if t < 0.0:
            return ("arming" if armed else "preflight"), up
        if t < self.takeoff_end:
            return "takeoff", up
        if t <= self.run.config.mission.duration_s:
            return "mission", up
        return ("landing" if up else "landed"), up

    def errors(self) -> str:
        """Worst live containment and tracking error, as the running companions log them."""
        worst: dict[str, tuple[float, str]] = {}
        for vid, child in self.run.children.items():
            if child.proc.poll() is not None:
                continue  # a dead companion's last row is not live
            path = self.flight_logs.get(vid)
            if path is None:
                found = sorted(
                    p
                    for p in child.flight_log_dir.glob(f"{vid}-*.csv")
                    if not p.name.endswith(".events.csv")
                )
                if not found:
                    continue
                path = self.flight_logs[vid] = found[-1]
            for line in reversed(tail_lines(path)):
                fields = line.split(",")
                try:
                    t, ex, ey, ez = (float(fields[k]) for k in self.err)
                except (IndexError, ValueError):
                    continue
                if not math.isnan(t):  # a mission-time row (nan before the start)
                    norm = (ex * ex + ey * ey + ez * ez) ** 0.5
                    kind = self.run.config.vehicle(vid).role.value
                    if not math.isnan(norm) and norm > worst.get(kind, (-1.0, ""))[0]:
                        worst[kind] = (norm, vid)
                break
        parts = [
            f"{name} {worst[role][0]:.3f} m ({worst[role][1]})"
            for role, name in (("follower", "containment"), ("leader", "tracking"))
            if role in worst
        ]
        return ", max error " + ", ".join(parts) if parts else ""

    def line(self, alive: int) -> str:
        n = len(self.run.config.vehicles)
        sample = self.sample()
        if sample is None:
            return f"waiting for links: companions running {alive}/{n}"
        t_bridge, rows = sample
        phase, up = self.phase(t_bridge, rows)
        return (
            f"{phase}: t = {t_bridge - self.offset:.1f} / "
            f"{self.run.config.mission.duration_s:g} s, {up}/{n} airborne, "
            f"companions running {alive}/{n}{self.errors()}"
        )


def latest_time(path: Path) -> float:
    """Bridge time of the last complete row of ``states.csv`` (cheap: reads the tail)."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read().decode(errors="replace").splitlines()
    except OSError:
        return -1e9
    for line in reversed(tail[:-1] if tail else []):
        head = line.split(",", 1)[0]
        with contextlib.suppress(ValueError):
            return float(head)
    return -1e9
