"""The fleet's wind: what the simulators call once per control step.

A :class:`VonKarmanWind` pre-generates a *frozen* turbulence field on a uniform 1-D grid per
channel (u along the mean wind, v lateral = up × along, w vertical) and samples it by linear
interpolation (one compiled call, `lookup.py`), so a call costs a few µs whatever the fleet size.

``shared=True`` (default): one field for the whole fleet, advected by the mean wind (Taylor's
hypothesis). Vehicle i at time t reads coordinate ``s_i = p_i·ŵ − W (t − start_s)``: nearby
vehicles see correlated gusts, and a hovering vehicle sees the field stream past at W. The field
is one-dimensional: vehicles side by side across the wind see the same gust.

``shared=False``: an independent field per vehicle, read at the vehicle's air-relative distance
``∫‖v_i − W_mean‖ dt`` (dt from successive calls, so such an instance is stateful).
"""

from __future__ import annotations

import math
import numbers
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from sitl_bridge.wind.lookup import interpolate
from sitl_bridge.wind.mil_spec import TurbulenceParameters
from sitl_bridge.wind.von_karman import discretize, filters_for, generate

FloatArray = NDArray[np.float64]

MAX_GRID_POINTS = 20_000_000
"""Cap on grid points over all channels and vehicles (≈ 0.5 GB at 3 doubles each)."""


def _grid_step(turbulence: TurbulenceParameters, grid_step_m: float | None) -> float:
    """The grid step: L_min/40 unless given, and never coarser than L_min/4."""
    shortest = min(turbulence.lengths)
    if grid_step_m is None:
        grid_step_m = shortest / 40.0
    step = _finite("grid_step_m", grid_step_m, low=0.0, strict=True)
    if step > shortest / 4.0:
        raise ValueError(f"grid_step_m must be <= L_min/4 = {shortest / 4.0:.4g} m, got {step}")
    return step


def _toward(mean_from_deg: float) -> np.ndarray:
    """Unit ENU vector the wind blows toward, from the direction it comes from (deg)."""
    theta = math.radians(mean_from_deg)
    return np.array([-math.sin(theta), -math.cos(theta), 0.0])


@runtime_checkable
class WindField(Protocol):
    def sample(self, t: float, positions: FloatArray, velocities: FloatArray) -> FloatArray:
        """Wind velocity (N, 3) ENU m/s at each vehicle; positions, velocities (N, 3) ENU."""
        ...


class CalmAir:
    """No wind at all."""

    def sample(self, t: float, positions: FloatArray, velocities: FloatArray) -> FloatArray:
        return np.zeros((len(positions), 3))


def _finite(name: str, value: object, *, low: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (v <= low if strict else v < low):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {low}, got {value!r}")
    return v


def _integer(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class VonKarmanWind:
    """Mean wind plus MIL-F-8785C Von Kármán turbulence, frozen and pre-generated.

    ``mean_from_deg`` is meteorological: the compass direction the wind blows *from* (0 = from
    north, so it blows toward −y in ENU; 90 = from east). Off (zero) before ``start_s``; mean
    and gusts are faded in together, linearly over ``ramp_s``. ``duration_s`` is the last
    simulation time the field must cover (t counted from 0, like ``start_s``); ``extent_m`` is
    how far along the wind a vehicle may sit from the origin (shared) or the slack for its own
    air-relative travel (per vehicle). Samples beyond the grid are clipped and counted in
    :attr:`out_of_range_samples`. The field ignores altitude, and with no mean wind a shared
    field stands still: only moving vehicles then see gusts (frozen turbulence).
    """

    def __init__(
        self,
        *,
        n_vehicles: int,
        turbulence: TurbulenceParameters,
        mean_speed_m_s: float,
        mean_from_deg: float,
        start_s: float,
        ramp_s: float = 0.0,
        shared: bool = True,
        seed: int = 0,
        duration_s: float,
        extent_m: float = 50.0,
        grid_step_m: float | None = None,
    ) -> None:
        self.n_vehicles = _integer("n_vehicles", n_vehicles, 1)
        if not isinstance(turbulence, TurbulenceParameters):
            raise ValueError(f"turbulence must be TurbulenceParameters, got {turbulence!r}")
        self.turbulence = turbulence
        self.mean_speed_m_s = _finite("mean_speed_m_s", mean_speed_m_s, low=0.0)
        self.mean_from_deg = _finite("mean_from_deg", mean_from_deg)
        self.start_s = _finite("start_s", start_s, low=0.0)
        self.ramp_s = _finite("ramp_s", ramp_s, low=0.0)
        if not isinstance(shared, bool):
            raise ValueError(f"shared must be a bool, got {shared!r}")
        self.shared = shared
        self.seed = _integer("seed", seed, 0)
        self.duration_s = _finite("duration_s", duration_s, low=self.start_s, strict=True)
        self.extent_m = _finite("extent_m", extent_m, low=0.0, strict=True)
        self.grid_step_m = step = _grid_step(turbulence, grid_step_m)

        toward = _toward(self.mean_from_deg)
        lateral = np.array([-toward[1], toward[0], 0.0])  # up × toward
        self.axes: FloatArray = np.array([toward, lateral, [0.0, 0.0, 1.0]])
        """Rows: unit vectors of u (toward which the wind blows), v and w, in ENU."""
        self.axes.flags.writeable = False
        self.mean_velocity: FloatArray = self.mean_speed_m_s * toward
        """Full-strength mean wind (3,) ENU m/s."""
        self.mean_velocity.flags.writeable = False

        advection = self.mean_speed_m_s * (self.duration_s - self.start_s)
        self.grid_points = math.ceil((advection + 2.0 * self.extent_m) / step) + 1
        """Grid points per channel (per vehicle when not shared)."""
        fields = 1 if shared else self.n_vehicles
        if 3 * fields * self.grid_points > MAX_GRID_POINTS:
            raise ValueError(
                f"duration_s/grid_step_m need {3 * fields * self.grid_points} grid points "
                f"(max {MAX_GRID_POINTS}); shorten duration_s or coarsen grid_step_m"
            )
        # Shared grid starts at s = -extent - advection; per-vehicle grids at distance 0.
        self._origin = -(self.extent_m + advection) if shared else 0.0
        self._table = self._build_table(fields)
        self._prepare_lookup(fields, step, toward)
        self.out_of_range_samples = 0
        """Vehicle samples that fell outside the pre-generated grid and were clipped."""

    def _prepare_lookup(self, fields: int, step: float, toward: FloatArray) -> None:
        """What every sample's grid lookup reuses (computed once, not per step)."""
        self._last = float(self.grid_points - 1)
        self._base = np.arange(fields, dtype=np.intp) * self.grid_points
        self._shared_base = np.zeros(self.n_vehicles, dtype=np.intp)
        self._inv_step = 1.0 / step
        self._toward_scaled = toward * self._inv_step
        self._distance = np.zeros(self.n_vehicles)
        self._t_last = self.start_s

    def _build_table(self, fields: int) -> FloatArray:
        """(fields · grid_points, 3) ENU gust + mean: the mean is baked in (interp is linear)."""
        filters = filters_for(self.turbulence)
        discrete = [discretize(f, self.grid_step_m) for f in filters]
        streams = np.random.SeedSequence(self.seed).spawn(3 * fields)
        local = np.empty((fields, self.grid_points, 3))
        for k in range(fields):
            for c, d in enumerate(discrete):
                rng = np.random.default_rng(streams[3 * k + c])
                local[k, :, c] = generate(d, self.grid_points, rng)
        table = local.reshape(-1, 3) @ self.axes + self.mean_velocity
        return np.ascontiguousarray(table)

    @property
    def memory_bytes(self) -> int:
        """Size of the pre-generated grid."""
        return int(self._table.nbytes)

    def ramp(self, t: float) -> float:
        """Amplitude factor in [0, 1]: 0 before start_s, then linear over ramp_s."""
        if t < self.start_s:
            return 0.0
        if self.ramp_s == 0.0:
            return 1.0
        return min(1.0, (t - self.start_s) / self.ramp_s)

    def sample(self, t: float, positions: FloatArray, velocities: FloatArray) -> FloatArray:
        """Wind velocity (N, 3) ENU m/s at each vehicle. Per vehicle, t must not decrease."""
        if positions.shape != (self.n_vehicles, 3):
            raise ValueError(f"positions must have shape ({self.n_vehicles}, 3)")
        if not t >= self.start_s:
            if math.isnan(t):
                raise ValueError("t must not be NaN")
            return np.zeros((self.n_vehicles, 3))
        if self.shared:
            x = positions @ self._toward_scaled
            x += (-self.mean_speed_m_s * (t - self.start_s) - self._origin) * self._inv_step
        else:
            dt = t - self._t_last
            if dt < 0.0:
                raise ValueError(f"t went backwards ({t} after {self._t_last})")
            self._t_last = t
            if dt > 0.0:
                rel = velocities - self.mean_velocity
                self._distance += np.sqrt(np.einsum("ij,ij->i", rel, rel)) * dt
            x = self._distance * self._inv_step
        return self._lookup(x, self.ramp(t))

    def _lookup(self, x: FloatArray, scale: float) -> FloatArray:
        out = np.empty((self.n_vehicles, 3))
        rows = self._base if not self.shared else self._shared_base
        clipped = interpolate(
            self._table, x, rows, self._last, self.grid_points - 2, float(scale), out
        )
        if clipped < 0:
            raise ValueError("positions and velocities must be finite")
        self.out_of_range_samples += clipped
        return out

    def gust_components(
        self, t: float, positions: FloatArray, velocities: FloatArray
    ) -> FloatArray:
        """Turbulence (N, 3) in the (u along, v lateral, w up) axes, ramp applied, mean removed.

        For recording; it calls :meth:`sample`, so per vehicle pass the same t as the step's
        ``sample`` call (a repeated t does not advance the vehicles).
        """
        wind = self.sample(t, positions, velocities)
        return (wind - self.ramp(t) * self.mean_velocity) @ self.axes.T
