"""PX4's ground truth put on mission time through the companions' own clocks.

The truth recorder stamps SIH's states on *host* time, but SIH steps its physics on PX4's clock,
and a loaded PX4 lets that clock fall behind the host's: on the 2-core host one SIH ran 1.1 %
slow with a 0.44 s stall, 1.4 s over a 130 s flight. A companion that takes its mission time from
its autopilot (``start = "autopilot_clock"``) then flies the mission on PX4's time, and one
constant offset between host and mission time scores it against the wrong point of the path
(0.65 m "tracking error" at 0.9 m/s). Each companion's flight log holds both clocks on every row
(``wall_time``, ``t``), so the truth is resampled onto a uniform mission-time grid through them.
With ``start = "fleet"`` mission time follows the companions' clocks and the warp is the
identity up to their tick jitter.
"""

from __future__ import annotations

import numpy as np

SMOOTH_S = 1.0
"""Width of the running median that takes a companion's tick jitter out of its clock offset."""


def clock_offsets(wall_s: np.ndarray, mission_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(recorder seconds, recorder seconds minus mission seconds) of one companion's rows, sorted
    by time, the offset's tick jitter taken out by a running median over :data:`SMOOTH_S`."""
    order = np.argsort(wall_s, kind="stable")
    wall, offset = wall_s[order], wall_s[order] - mission_t[order]
    if len(wall) < 3:
        return wall, offset
    rate = (len(wall) - 1) / max(wall[-1] - wall[0], 1e-9)
    half = max(1, int(SMOOTH_S * rate / 2))
    padded = np.pad(offset, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    return wall, np.median(windows, axis=1)


def mission_time(host_t: np.ndarray, clocks: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Mission time at each recorder time: the median over companions of host time minus its
    offset there (held at the ends of its log), made non-decreasing."""
    if not clocks:
        raise ValueError("no companion logged a mission time: nothing to score")
    each = np.stack([host_t - np.interp(host_t, wall, off) for wall, off in clocks])
    return np.maximum.accumulate(np.median(each, axis=0))


def resample(truth: dict[str, np.ndarray], mission_t: np.ndarray, grid_s: float) -> dict:
    """The truth's columns on a uniform mission-time grid (``t`` becomes mission time): numbers
    interpolated linearly in recorder time, text columns (``mode``) from the nearest earlier row."""
    grid = np.arange(mission_t[0], mission_t[-1] + grid_s / 2, grid_s)
    host = np.interp(grid, mission_t, truth["t"])
    out: dict[str, np.ndarray] = {"t": grid}
    rows = np.clip(np.searchsorted(truth["t"], host, side="right") - 1, 0, len(truth["t"]) - 1)
    for name, col in truth.items():
        if name == "t":
            continue
        if col.dtype.kind in "fiu":
            out[name] = np.stack(
                [np.interp(host, truth["t"], col[:, j]) for j in range(col.shape[1])], axis=1
            )
        else:
            out[name] = col[rows]
    return out
