"""The numba settings every compiled kernel of the simulator uses, in one place.

Compiled once and cached on disk; numpy's error model (a division by zero gives inf or NaN
instead of raising), so a kernel never leaves the fleet half-stepped.
"""

from __future__ import annotations

from types import MappingProxyType

JIT = MappingProxyType({"cache": True, "error_model": "numpy"})
"""``njit(**JIT)``: every kernel."""
JIT_INLINE = MappingProxyType({**JIT, "inline": "always"})
"""Small leaf functions, inlined at numba-IR level (a 4x speed-up of RK4 measured on the kernel)."""
