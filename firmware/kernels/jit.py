"""The one decorator every firmware kernel uses: `hal.jit.kernel` (numba's `njit`, cache on,
fastmath off; why there)."""

from __future__ import annotations

from hal.jit import kernel

__all__ = ["kernel"]
