"""The plant contract: what ``fleet sim``, ``fleet sweep`` and the world need of a batched plant.

:class:`~sitl_bridge.vehicle.plant.SixDofPlant` (rigid body + PX4-like cascade) and
:class:`~sitl_bridge.vehicle.reduced.ReducedPlant` (the paper's reduced model) both satisfy it;
tests/unit/test_contracts.py checks each against it, as ``SlidingLaw`` is checked for the laws.
The emulated PX4 of ``sitl-bridge`` needs more of the 6-DOF plant (rotors, the cascade's
parameters) and takes a ``SixDofPlant``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class PlantSetpoints(Protocol):
    """Offboard setpoints of every vehicle, world ENU (NaN = unset, PX4's ignore bits)."""

    acceleration: np.ndarray
    """(N, 3) acceleration setpoint (gravity excluded: zero means hover), m/s^2."""
    yaw_rate: np.ndarray
    """(N,) yaw-rate setpoint, rad/s."""


@runtime_checkable
class Plant(Protocol):
    """N vehicles in one batch, stepped together."""

    armed: np.ndarray
    """(N,) bool, writable: a disarmed vehicle produces no thrust."""

    @property
    def setpoint(self) -> PlantSetpoints: ...

    @property
    def position(self) -> np.ndarray:
        """(N, 3) world ENU, m (read-only)."""
        ...

    @property
    def velocity(self) -> np.ndarray:
        """(N, 3) world ENU, m/s."""
        ...

    @property
    def yaw(self) -> np.ndarray:
        """(N,) rad, counter-clockwise from east."""
        ...

    @property
    def yaw_rate(self) -> np.ndarray:
        """(N,) rad/s about up."""
        ...

    @property
    def tilt(self) -> np.ndarray:
        """(N,) angle between body up and world up, rad (0 for a model without attitude)."""
        ...

    @property
    def landed(self) -> np.ndarray:
        """(N,) bool: on the ground and not moving."""
        ...

    def reset(self, positions: np.ndarray, yaws: np.ndarray) -> None:
        """Place every vehicle at rest, disarmed, at ``positions`` (N, 3) with ``yaws`` (N,)."""
        ...

    def step(self, dt: float, wind: np.ndarray) -> None:
        """Advance ``dt`` seconds in the air velocity ``wind`` (N, 3) world ENU, m/s."""
        ...
