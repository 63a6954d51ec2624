"""The numba settings of the control math's compiled kernels (the same as the simulator's).

Cached on disk; numpy's error model (a division by zero gives inf or NaN, never an exception),
and no fastmath: each kernel does the float operations of the numpy code it replaced, in the
same order, so its results are the same bit for bit (tests/unit/test_control_kernels.py).
"""

from __future__ import annotations

from types import MappingProxyType

JIT = MappingProxyType({"cache": True, "error_model": "numpy"})
"""``njit(**JIT)``: every kernel."""
