"""A run's recorded samples: fixed-size arrays filled in place, written out once at the end."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class FlightRecord:
    """Samples of every vehicle at the record rate; arrays shaped (T, N, ...), config order."""

    ids: tuple[str, ...]
    roles: tuple[str, ...]
    capacity: int
    count: int = 0
    t: np.ndarray = field(init=False)
    position: np.ndarray = field(init=False)
    velocity: np.ndarray = field(init=False)
    yaw: np.ndarray = field(init=False)
    yaw_rate: np.ndarray = field(init=False)
    desired: np.ndarray = field(init=False)
    """(T, N, 4) xi_d (leaders) or xi_dc (followers)."""
    error: np.ndarray = field(init=False)
    """(T, N, 4) tracking error (leaders) or containment error e_c (followers)."""
    sigma: np.ndarray = field(init=False)
    gains: np.ndarray = field(init=False)
    command: np.ndarray = field(init=False)
    """(T, N, 4) [ax, ay, az, yaw''] as sent."""
    yaw_rate_command: np.ndarray = field(init=False)
    saturated: np.ndarray = field(init=False)
    wind: np.ndarray = field(init=False)
    tilt: np.ndarray = field(init=False)
    safety_intervened: np.ndarray = field(init=False)
    """(T, N) bool: the safety filter changed this vehicle's command at this sample."""
    safety_correction: np.ndarray = field(init=False)
    """(T, N) |a_sent - a_nominal| of the safety filter, m/s^2."""
    safety_fallback: np.ndarray = field(init=False)
    """(T, N) bool: the filter's QP was infeasible and its fallback was sent."""

    def __post_init__(self) -> None:
        t, n = self.capacity, len(self.ids)
        self.t = np.zeros(t)
        self.position = np.zeros((t, n, 3))
        self.velocity = np.zeros((t, n, 3))
        self.yaw = np.zeros((t, n))
        self.yaw_rate = np.zeros((t, n))
        self.desired = np.zeros((t, n, 4))
        self.error = np.zeros((t, n, 4))
        self.sigma = np.zeros((t, n, 4))
        self.gains = np.zeros((t, n, 4))
        self.command = np.zeros((t, n, 4))
        self.yaw_rate_command = np.zeros((t, n))
        self.saturated = np.zeros((t, n), dtype=bool)
        self.wind = np.zeros((t, n, 3))
        self.tilt = np.zeros((t, n))
        self.safety_intervened = np.zeros((t, n), dtype=bool)
        self.safety_correction = np.zeros((t, n))
        self.safety_fallback = np.zeros((t, n), dtype=bool)

    def trimmed(self) -> FlightRecord:
        """A view holding only the filled samples."""
        return self._with(lambda series: series[: self.count], self.count)

    def select(self, mask: np.ndarray) -> FlightRecord:
        """A copy holding only the filled samples where ``mask`` (over ``count``) is true."""
        return self._with(lambda series: series[: self.count][mask], int(np.count_nonzero(mask)))

    def without(self, drop: set[str]) -> FlightRecord:
        """A copy of the filled samples without the vehicles in ``drop`` (lost ones, say)."""
        keep = [i for i, vid in enumerate(self.ids) if vid not in drop]
        out = self._with(
            lambda series: (
                series[: self.count] if series.ndim == 1 else series[: self.count][:, keep]
            ),
            self.count,
        )
        out.ids = tuple(self.ids[i] for i in keep)
        out.roles = tuple(self.roles[i] for i in keep)
        return out

    def _with(self, take, count: int) -> FlightRecord:
        out = FlightRecord.__new__(FlightRecord)
        out.ids, out.roles, out.capacity, out.count = self.ids, self.roles, count, count
        for name in SERIES:
            setattr(out, name, take(getattr(self, name)))
        return out

    @property
    def is_leader(self) -> np.ndarray:
        return np.array([r == "leader" for r in self.roles])

    def write_csv(self, path: Path) -> None:
        """``states.csv``: long format, one row per vehicle per sample (architecture contract)."""
        from sitl_bridge.fleet.states_csv import write_states_csv

        write_states_csv(self.trimmed(), path)


SERIES = (
    "t",
    "position",
    "velocity",
    "yaw",
    "yaw_rate",
    "desired",
    "error",
    "sigma",
    "gains",
    "command",
    "yaw_rate_command",
    "saturated",
    "wind",
    "tilt",
    "safety_intervened",
    "safety_correction",
    "safety_fallback",
)
"""Every per-sample array of a :class:`FlightRecord`, in declaration order."""
