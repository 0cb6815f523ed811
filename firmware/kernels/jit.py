"""The decorators every firmware kernel uses: `hal.jit.kernel` (numba's `njit`, cache on,
fastmath off; why there) and `hal.jit.inlined` for small helpers called with constants."""

from __future__ import annotations

from hal.jit import inlined, kernel

__all__ = ["inlined", "kernel"]
