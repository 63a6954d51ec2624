"""``states.csv`` of a :class:`~sitl_bridge.fleet.record.FlightRecord`, written fast.

One ``%`` format per row over Python floats taken from one (rows, columns) array, instead of a
``csv.writer`` row of per-value f-strings: the same text byte for byte (``%.5g`` and
``format(v, ".5g")`` share CPython's float formatting; ids and roles are quoted by ``csv`` once,
and rows end in ``\\r\\n`` as ``csv.writer`` ends them), about five times faster.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

HEADER = (
    "t,vehicle,x,y,z,yaw,vx,vy,vz,role,x_des,y_des,z_des,yaw_des,error_m,"
    "ax_cmd,ay_cmd,az_cmd,yaw_rate_cmd,k_x,k_y,k_z,k_yaw,sigma_x,sigma_y,sigma_z,sigma_yaw,"
    "saturated,wind_x,wind_y,wind_z,tilt,safety_intervened,safety_correction,safety_fallback"
)
"""The contract's columns (docs/architecture.md), in order."""
_ROW = (
    "%s,%s,"  # t, vehicle
    + ",".join(["%.5g"] * 7)  # x y z yaw vx vy vz
    + ",%s,"  # role
    + ",".join(["%.5g"] * 17)  # desired (4), error_m, command (3), yaw rate, gains, sigma
    + ",%d,"  # saturated
    + ",".join(["%.4g"] * 4)  # wind (3), tilt
    + ",%d,%.4g,%d\r\n"  # safety_intervened, safety_correction, safety_fallback
)


def _quoted(field: str) -> str:
    """``field`` as ``csv.writer`` writes it (quoted only when it has to be)."""
    buf = io.StringIO()
    csv.writer(buf).writerow([field])
    return buf.getvalue()[:-2]


def columns(rec) -> np.ndarray:
    """(T, N, 30) every numeric column of the file after ``t`` and the names, in order."""
    error_norm = np.linalg.norm(rec.error[..., :3], axis=-1)
    return np.concatenate(
        [
            rec.position,
            rec.yaw[..., None],
            rec.velocity,
            rec.desired,
            error_norm[..., None],
            rec.command[..., :3],
            rec.yaw_rate_command[..., None],
            rec.gains,
            rec.sigma,
            rec.saturated[..., None],
            rec.wind,
            rec.tilt[..., None],
            rec.safety_intervened[..., None],
            rec.safety_correction[..., None],
            rec.safety_fallback[..., None],
        ],
        axis=-1,
    )


def write_states_csv(rec, path: Path) -> None:
    """Write ``rec`` (already trimmed to its filled samples) to ``path``."""
    ids = [_quoted(v) for v in rec.ids]
    roles = [_quoted(r) for r in rec.roles]
    table = columns(rec).tolist()
    times = [f"{t:.3f}" for t in rec.t[: rec.count].tolist()]
    row = _ROW
    with path.open("w", newline="") as fh:
        fh.write(HEADER + "\r\n")
        for k, t in enumerate(times):
            lines = []
            for i, values in enumerate(table[k]):
                lines.append(row % (t, ids[i], *values[:7], roles[i], *values[7:]))
            fh.write("".join(lines))
