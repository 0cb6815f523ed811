"""Small dense linear algebra for the kernels: LU with partial pivoting, solve, inverse.

numba's own `np.linalg` needs SciPy's LAPACK, which the firmware does not depend on; these are
the textbook algorithms (Golub & Van Loan, Alg. 3.4.1) for the 6x6 systems of the kinematics.
"""

from __future__ import annotations

import numpy as np

from firmware.kernels.jit import kernel


@kernel
def lu_factor(a: np.ndarray, piv: np.ndarray) -> bool:
    """Factor square `a` in place (P a = L U, unit L below the diagonal); False if singular."""
    n = a.shape[0]
    for k in range(n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > big:
                big = v
                p = i
        piv[k] = p
        if big == 0.0 or big != big:
            return False
        if p != k:
            for j in range(n):
                t = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = t
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            a[i, k] *= inv
            f = a[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
    return True


@kernel
def lu_solve(lu: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    """Solve a x = b in place (`b` becomes x) with the factors of `lu_factor`."""
    n = lu.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            t = b[k]
            b[k] = b[p]
            b[p] = t
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]


@kernel
def solve_into(a: np.ndarray, b: np.ndarray, x: np.ndarray, work: np.ndarray,
               piv: np.ndarray) -> bool:
    """x = a⁻¹ b without touching `a` (`work` is an (n, n) scratch); False if a is singular."""
    n = a.shape[0]
    for i in range(n):
        x[i] = b[i]
        for j in range(n):
            work[i, j] = a[i, j]
    if not lu_factor(work, piv):
        return False
    lu_solve(work, piv, x)
    return True


@kernel
def inverse_into(a: np.ndarray, out: np.ndarray, work: np.ndarray, col: np.ndarray,
                 piv: np.ndarray) -> bool:
    """out = a⁻¹ (`work` (n, n) and `col` (n,) are scratch); False if a is singular."""
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            work[i, j] = a[i, j]
    if not lu_factor(work, piv):
        return False
    for j in range(n):
        for i in range(n):
            col[i] = 0.0
        col[j] = 1.0
        lu_solve(work, piv, col)
        for i in range(n):
            out[i, j] = col[i]
    return True
