"""The one decorator every kernel uses: numba's `njit` with the cache on and fastmath off.

fastmath would let LLVM reassociate sums, so a kernel's result would no longer be the IEEE result
its numpy reference is tested against (and could differ between machines).
"""

from __future__ import annotations

import numba

kernel = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
"""Decorate a function as a compiled firmware kernel."""
