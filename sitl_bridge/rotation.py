"""Quaternion helpers shared by the rigid body (``vehicle``) and the cascade (``flight_control``).

Quaternions are (w, x, y, z) and rotate body FLU into world ENU. Here, below both, so the
cascade need not import the physics that runs it.
"""

from __future__ import annotations

from numba import njit

from sitl_bridge.jit import JIT_INLINE


@njit(**JIT_INLINE)
def rotation_matrix(qw, qx, qy, qz):
    """Body → world rotation matrix of a unit quaternion, row-major as a 9-tuple."""
    return (
        1.0 - 2.0 * (qy * qy + qz * qz),
        2.0 * (qx * qy - qw * qz),
        2.0 * (qx * qz + qw * qy),
        2.0 * (qx * qy + qw * qz),
        1.0 - 2.0 * (qx * qx + qz * qz),
        2.0 * (qy * qz - qw * qx),
        2.0 * (qx * qz - qw * qy),
        2.0 * (qy * qz + qw * qx),
        1.0 - 2.0 * (qx * qx + qy * qy),
    )
