"""A finished run directory as the view's frames: ``states.csv`` at any time, trails, wind.

:func:`load_run` reads and checks ``states.csv`` (the run-directory contract: long format
``t,vehicle,x,y,z,...``) once; :meth:`Replay.frame` answers the same snapshot shape as the live
model, with the states of the last sample at or before the asked time, so the page draws both
with one code path. A bad directory is one :class:`ReplayError` line.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl_bridge.fleet.view.model import FleetInfo, banners, frame_summary

REQUIRED = ("t", "vehicle", "x", "y", "z")
_NUMERIC = (
    "x", "y", "z", "vx", "vy", "vz", "x_des", "y_des", "z_des", "yaw_des", "error_m",
    "k_x", "k_y", "k_z", "k_yaw", "wind_x", "wind_y", "wind_z", "safety_intervened",
)  # fmt: skip
_TRAIL_POINTS = 1500
DEFAULT_SAFETY_M = 0.3


class ReplayError(ValueError):
    """A run directory the view cannot replay (one line)."""


@dataclass(frozen=True)
class _Track:
    t: np.ndarray
    columns: dict[str, np.ndarray]
    interventions: np.ndarray


class Replay:
    """One run directory, loaded."""

    def __init__(self, directory: Path, info: FleetInfo, tracks: dict[str, _Track]) -> None:
        self.directory = directory
        self.info = info
        self._tracks = tracks
        self.t0 = min(float(tr.t[0]) for tr in tracks.values())
        self.t1 = max(float(tr.t[-1]) for tr in tracks.values())

    def meta(self) -> dict[str, Any]:
        """Time range and every vehicle's downsampled trail (sent to the page once)."""
        trails = {}
        for vid, tr in self._tracks.items():
            step = max(1, len(tr.t) // _TRAIL_POINTS)
            pick = slice(None, None, step)
            c = tr.columns
            trails[vid] = np.stack([tr.t[pick], c["x"][pick], c["y"][pick], c["z"][pick]], 1)
            trails[vid] = np.round(trails[vid], 4).tolist()
        return {"t0": self.t0, "t1": self.t1, "trails": trails, "directory": str(self.directory)}

    def frame(self, t: float) -> dict[str, Any]:
        """The states of ``states.csv`` at the last sample at or before ``t`` (clamped)."""
        t = min(max(t, self.t0), self.t1)
        vehicles: dict[str, dict[str, Any]] = {}
        for vid, tr in self._tracks.items():
            k = max(0, int(np.searchsorted(tr.t, t + 1e-9, side="right")) - 1)
            vehicles[vid] = _row(vid, self.info.roles[vid], tr, k)
        snap = frame_summary(self.info, vehicles, wind_source="truth")
        snap["mode"] = "replay"
        snap["t"] = t
        snap["banners"] = banners(self.info, vehicles, snap["closest"])
        snap["commands"] = []
        return snap


def _row(vid: str, role: str, tr: _Track, k: int) -> dict[str, Any]:
    c = tr.columns

    def get(name: str) -> float | None:
        col = c.get(name)
        if col is None or not math.isfinite(col[k]):
            return None
        return float(col[k])

    def vec(*names: str) -> list[float | None] | None:
        values = [get(n) for n in names]
        return None if all(v is None for v in values) else values

    wind = vec("wind_x", "wind_y", "wind_z")
    gains = [g for g in (get("k_x"), get("k_y"), get("k_z"), get("k_yaw")) if g is not None]
    return {
        "id": vid,
        "role": role,
        "t": float(tr.t[k]),
        "status": "replay",
        "lost": False,
        "seen": True,
        "phase": None,
        "position": vec("x", "y", "z"),
        "velocity": vec("vx", "vy", "vz"),
        "desired": vec("x_des", "y_des", "z_des", "yaw_des"),
        "error_m": get("error_m"),
        "gain": max(gains) if gains else None,
        "safety_interventions": int(tr.interventions[k]),
        "mesh": {},
        "link": {},
        "errors": [],
        "wind": None if wind is None or None in wind else {"velocity": wind, "age_s": 0.0},
    }


def load_run(directory: Path, config_path: Path | None = None) -> Replay:
    """Read ``DIR/states.csv`` (and the fleet's name and safety distance, where known)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ReplayError(f"{directory}: not a run directory (no such directory)")
    path = directory / "states.csv"
    if not path.is_file():
        raise ReplayError(f"{directory}: no states.csv (not a fleet sim/sitl run directory)")
    rows = _read_rows(path)
    tracks, roles = _tracks(path, rows)
    name, safety = _fleet_facts(directory, config_path)
    info = FleetInfo(name, tuple(tracks), roles, safety)
    return Replay(directory, info, tracks)


def _read_rows(path: Path) -> dict[str, list[list[str]]]:
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise ReplayError(f"{path}: empty")
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise ReplayError(f"{path}: no column {missing[0]!r} (header {header[:6]})")
            index = {c: header.index(c) for c in header}
            by_vehicle: dict[str, list[list[str]]] = {}
            for row in reader:
                if len(row) != len(header):
                    raise ReplayError(
                        f"{path}:{reader.line_num}: {len(row)} fields, expected {len(header)}"
                    )
                by_vehicle.setdefault(row[index["vehicle"]], []).append(row)
    except UnicodeDecodeError:
        raise ReplayError(f"{path}: not UTF-8 text") from None
    except csv.Error as exc:
        raise ReplayError(f"{path}: {exc}") from None
    if not by_vehicle:
        raise ReplayError(f"{path}: no rows")
    by_vehicle["__header__"] = [header]
    return by_vehicle


def _tracks(path: Path, rows: dict[str, list[list[str]]]) -> tuple[dict[str, _Track], dict]:
    header = rows.pop("__header__")[0]
    index = {c: header.index(c) for c in header}
    tracks, roles = {}, {}
    for vid, vrows in rows.items():
        cols = {}
        for name in ("t", *(_n for _n in _NUMERIC if _n in index)):
            try:
                cols[name] = np.array([float(r[index[name]]) for r in vrows])
            except ValueError as exc:
                raise ReplayError(f"{path}: vehicle {vid[:32]!r}, column {name}: {exc}") from None
        t = cols.pop("t")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise ReplayError(f"{path}: vehicle {vid[:32]!r}: times not finite and increasing")
        done = cols.get("safety_intervened", np.zeros_like(t))
        tracks[vid] = _Track(t, cols, np.cumsum(np.nan_to_num(done) > 0))
        role = vrows[0][index["role"]] if "role" in index else "follower"
        roles[vid] = role if role in ("leader", "follower") else "follower"
    return tracks, roles


def _fleet_facts(directory: Path, config_path: Path | None) -> tuple[str, float]:
    """Fleet name and safety distance: the given fleet file, the run's copy, or metrics.json."""
    for candidate in (config_path, directory / "fleet.toml"):
        if candidate is not None and candidate.is_file():
            try:
                data = tomllib.loads(candidate.read_text(encoding="utf-8"))
                fleet = data.get("fleet", {})
                return str(fleet.get("name", directory.name)), float(fleet["safety_distance_m"])
            except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, UnicodeError):
                raise ReplayError(f"{candidate}: no readable [fleet] safety_distance_m") from None
    try:
        metrics = json.loads((directory / "metrics.json").read_text(encoding="utf-8"))
        safety = float(metrics["safety_distance_m"])
        if math.isfinite(safety) and safety > 0:
            return directory.name, safety
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return directory.name, DEFAULT_SAFETY_M
