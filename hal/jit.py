"""The one numba decorator of every compiled kernel, and numba's first dispatch without SciPy.

`kernel` is numba's `njit` with the cache on and fastmath off: fastmath would let LLVM
reassociate sums, so a kernel's result would no longer be the IEEE result its reference is
tested against (and could differ between machines). The firmware's kernels use it through
`firmware.kernels.jit`.

numba's first dispatch in a process loads its lowering registries, and with them numba imports
SciPy's BLAS (`scipy.linalg`, a few hundred ms) for `np.dot` and friends whenever SciPy is
installed. No kernel uses BLAS or LAPACK, so the warm-ups dispatch inside
`registries_without_scipy`: the registries load as numba loads them without SciPy, and a kernel
calling a BLAS routine would fail to compile, which the kernel tests see.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

import numba

kernel = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
"""Decorate a function as a compiled kernel."""

_SCIPY_BLAS = "scipy.linalg.cython_blas"  # what numba.np.linalg.ensure_blas imports


@contextmanager
def registries_without_scipy() -> Iterator[None]:
    """numba's registries load (at the first dispatch) as if SciPy were absent: no BLAS import."""
    if _SCIPY_BLAS in sys.modules:  # already imported by someone: nothing to save
        yield
        return
    sys.modules[_SCIPY_BLAS] = None  # an import of it raises ImportError (the import protocol)
    try:
        yield
    finally:
        if sys.modules.get(_SCIPY_BLAS, 0) is None:
            del sys.modules[_SCIPY_BLAS]
