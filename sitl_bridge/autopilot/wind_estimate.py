"""PX4's wind estimate, as its WIND_COV stream shows it (read in PX4's ``WIND_COV.hpp`` and
``EKF2.cpp``, v1.17 development line).

A multicopter's EKF2 estimates wind only with drag fusion on (``EKF2_DRAG_CTRL`` 1; PX4's
default is 0, so a stock SIH sends no WIND_COV at all). Its wind states start the first time
the vehicle is in the air and stay on after landing; until then the wind topic is never
published and the stream sends nothing (REQUEST_MESSAGE is DENIED). The message: ``wind_x``
north and ``wind_y`` east (the air's velocity, m/s), ``wind_z`` 0, ``var_horiz`` the sum of the
north and east variances, ``var_vert`` 0, ``wind_alt`` AMSL, accuracies 0.

The emulated estimate is the plant's wind at the vehicle (no estimator lag or noise, as for the
other streams), horizontal only, with a fixed converged variance.
"""

from __future__ import annotations

CONVERGED_VARIANCE = 0.05
"""``var_horiz`` sent, (m/s)²: a converged drag-fusion estimate's north + east variance."""


class WindEstimate:
    """Whether this autopilot's EKF has wind states yet (drag fusion on, airborne once)."""

    __slots__ = ("active",)

    def __init__(self) -> None:
        self.active = False

    def update(self, landed: bool, drag_fusion: bool) -> None:
        """Once per physics step: the states start in the air and are kept after landing;
        turning drag fusion off stops the stream (no more wind topic)."""
        if not drag_fusion:
            self.active = False
        elif not landed:
            self.active = True
