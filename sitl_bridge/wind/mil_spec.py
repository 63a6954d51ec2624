"""MIL-F-8785C turbulence intensities, scale lengths and mean-wind profile.

Every scale length here follows the **MIL-F-8785C** convention (low altitude: ``L_w = h``,
``L_u = L_v``), the one the forming filters in :mod:`sitl_bridge.wind.von_karman` are written
for. MIL-HDBK-1797 writes the v and w spectra with ``2.678 L`` instead of ``1.339 L``, i.e. its
``L_v, L_w`` are half of these: never feed its lengths to these filters.

Heights are above ground. The standard's formulas are in feet and knots; the public functions
take and return SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType

import numpy as np

FT_M = 0.3048
"""One foot in metres."""
KT_M_S = 1852.0 / 3600.0
"""One knot in m/s."""

LOW_ALTITUDE_TOP_FT = 1000.0
"""Upper end of the low-altitude model."""
HIGH_ALTITUDE_BOTTOM_FT = 2000.0
"""Lower end of the medium/high-altitude model; linear interpolation in between."""
MIN_HEIGHT_FT = 10.0
"""The low-altitude formulas and the wind profile are not defined nearer the ground."""
HIGH_ALTITUDE_SCALE_FT = 2500.0
"""Von Kármán scale length above 2000 ft, all three axes (MIL-F-8785C convention)."""
ROUGHNESS_FT = 0.15
"""z0 of the mean-wind log profile (MIL-F-8785C; "terminal flight phases" is *unverified*)."""


class Intensity(StrEnum):
    """The standard's qualitative turbulence levels."""

    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"


W20_KT = MappingProxyType({Intensity.LIGHT: 15.0, Intensity.MODERATE: 30.0, Intensity.SEVERE: 45.0})
"""Wind speed at 20 ft that defines each level at low altitude (MIL-F-8785C)."""

EXCEEDANCE_PROBABILITY = MappingProxyType(
    {Intensity.LIGHT: 1e-2, Intensity.MODERATE: 1e-3, Intensity.SEVERE: 1e-5}
)
"""Probability-of-exceedance curve used for each level above 2000 ft."""

HIGH_ALTITUDE_FT = (
    500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0,
    35000.0, 45000.0, 55000.0, 65000.0, 75000.0, 80000.0,
)  # fmt: skip
"""Altitude breakpoints of :data:`HIGH_ALTITUDE_SIGMA_FT_S`."""

HIGH_ALTITUDE_SIGMA_FT_S = MappingProxyType(
    {
        2e-1: (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        1e-1: (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        1e-2: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
        1e-3: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
        1e-4: (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
        1e-5: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
        1e-6: (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
    }
)
"""σ (ft/s, all three axes) vs altitude per probability of exceedance, MIL-F-8785C Fig. 7.

*Partly unverified.* These are readings of a figure. They agree digit for digit across three
independent public transcriptions (MathWorks Aerospace Blockset generated code, JSBSim FGWinds,
RotorS gazebo wind plugin), but have not been checked against the standard's figure itself;
expect the reading precision of a digitised curve (≈ ±0.2 ft/s). Beyond the last breakpoint the
value is held, not extrapolated.
"""


@dataclass(frozen=True, slots=True)
class TurbulenceParameters:
    """Intensities and MIL-F-8785C scale lengths of the three turbulence components.

    Axes are the turbulence axes: u along the mean wind, v lateral (horizontal), w vertical.
    """

    sigma_u: float
    """RMS of the along-wind component, m/s."""
    sigma_v: float
    """RMS of the lateral horizontal component, m/s."""
    sigma_w: float
    """RMS of the vertical component, m/s."""
    length_u: float
    """Scale length of u, m (MIL-F-8785C: the u integral scale)."""
    length_v: float
    """Scale length of v, m (MIL-F-8785C convention: twice the MIL-HDBK-1797 value)."""
    length_w: float
    """Scale length of w, m (MIL-F-8785C convention: twice the MIL-HDBK-1797 value)."""

    def __post_init__(self) -> None:
        for name in ("sigma_u", "sigma_v", "sigma_w"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("length_u", "length_v", "length_w"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """(σ_u, σ_v, σ_w), m/s."""
        return (self.sigma_u, self.sigma_v, self.sigma_w)

    @property
    def lengths(self) -> tuple[float, float, float]:
        """(L_u, L_v, L_w), m."""
        return (self.length_u, self.length_v, self.length_w)

    @classmethod
    def isotropic(cls, sigma: float, length: float) -> TurbulenceParameters:
        """Same σ and L on all axes (what the standard prescribes above 2000 ft)."""
        return cls(sigma, sigma, sigma, length, length, length)


def _height_ft(altitude_m: float) -> float:
    if not math.isfinite(altitude_m):
        raise ValueError(f"altitude_m must be finite, got {altitude_m!r}")
    return max(altitude_m / FT_M, MIN_HEIGHT_FT)


def w20_for(intensity: Intensity | str) -> float:
    """Wind speed at 20 ft defining a turbulence level, m/s."""
    return W20_KT[Intensity(intensity)] * KT_M_S


def mean_wind_speed(altitude_m: float, w20: float) -> float:
    """MIL-F-8785C log profile W(h) = W20 ln(h/z0)/ln(20/z0), z0 = 0.15 ft, h >= 10 ft.

    A low-altitude profile: it keeps growing above 1000 ft, where the standard does not apply it.
    """
    if not (math.isfinite(w20) and w20 >= 0.0):
        raise ValueError(f"w20 must be finite and >= 0, got {w20!r}")
    h = _height_ft(altitude_m)
    return w20 * math.log(h / ROUGHNESS_FT) / math.log(20.0 / ROUGHNESS_FT)


def _low_altitude(h_ft: float, w20_ft_s: float) -> tuple[float, float, float, float]:
    """(σ_u = σ_v, σ_w, L_u = L_v, L_w) in ft and ft/s, h in [10, 1000] ft."""
    k = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * w20_ft_s
    return sigma_w / k**0.4, sigma_w, h_ft / k**1.2, h_ft


def _high_altitude(h_ft: float, probability: float) -> tuple[float, float, float, float]:
    """(σ_u = σ_v, σ_w, L_u = L_v, L_w) in ft and ft/s, h >= 2000 ft."""
    sigma = float(np.interp(h_ft, HIGH_ALTITUDE_FT, HIGH_ALTITUDE_SIGMA_FT_S[probability]))
    return sigma, sigma, HIGH_ALTITUDE_SCALE_FT, HIGH_ALTITUDE_SCALE_FT


def turbulence_at(
    altitude_m: float,
    intensity: Intensity | str | None = None,
    *,
    w20_m_s: float | None = None,
) -> TurbulenceParameters:
    """MIL-F-8785C Von Kármán parameters at a height above ground.

    Give exactly one of ``intensity`` (light/moderate/severe: sets W20 below 1000 ft and the
    exceedance curve above 2000 ft) or ``w20_m_s`` (low altitude only: above 1000 ft the standard
    needs an exceedance probability, which a wind speed does not give).
    """
    if (intensity is None) == (w20_m_s is None):
        raise ValueError("give exactly one of intensity or w20_m_s")
    h = _height_ft(altitude_m)
    if intensity is not None:
        level = Intensity(intensity)
        w20_ft_s = W20_KT[level] * KT_M_S / FT_M
        probability = EXCEEDANCE_PROBABILITY[level]
    else:
        assert w20_m_s is not None
        if not (math.isfinite(w20_m_s) and w20_m_s >= 0.0):
            raise ValueError(f"w20_m_s must be finite and >= 0, got {w20_m_s!r}")
        if h > LOW_ALTITUDE_TOP_FT:
            raise ValueError("w20_m_s only defines turbulence below 1000 ft; give an intensity")
        w20_ft_s = w20_m_s / FT_M
        probability = math.nan
    if h <= LOW_ALTITUDE_TOP_FT:
        s_uv, s_w, l_uv, l_w = _low_altitude(h, w20_ft_s)
    elif h >= HIGH_ALTITUDE_BOTTOM_FT:
        s_uv, s_w, l_uv, l_w = _high_altitude(h, probability)
    else:
        low = _low_altitude(LOW_ALTITUDE_TOP_FT, w20_ft_s)
        high = _high_altitude(HIGH_ALTITUDE_BOTTOM_FT, probability)
        a = (h - LOW_ALTITUDE_TOP_FT) / (HIGH_ALTITUDE_BOTTOM_FT - LOW_ALTITUDE_TOP_FT)
        s_uv, s_w, l_uv, l_w = ((1.0 - a) * lo + a * hi for lo, hi in zip(low, high, strict=True))
    return TurbulenceParameters(
        sigma_u=s_uv * FT_M,
        sigma_v=s_uv * FT_M,
        sigma_w=s_w * FT_M,
        length_u=l_uv * FT_M,
        length_v=l_uv * FT_M,
        length_w=l_w * FT_M,
    )
