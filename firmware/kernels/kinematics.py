"""Compiled Stewart kinematics: rotation (Eq. 1), struts, Jacobian J_p (Eq. 10), Newton-Raphson FK.

References: firmware/rotation.py `rotation_matrix`, firmware/kinematics.py `jacobian`,
`forward_kinematics` (same algorithm step for step: chord steps while the residual shrinks
100-fold, the 1-norm condition number from the inverse the step needs).
Geometry arrays are the (3, 6) column layouts of `LegGeometry` (struts as columns).
"""

from __future__ import annotations

import math

import numpy as np

from firmware.kernels.jit import kernel
from firmware.kernels.linalg import inverse_into

FK_CONVERGED = 0
FK_NOT_CONVERGED = 1
FK_SINGULAR = 2
FK_BAD_LENGTHS = 3
"""The target lengths are not all finite and positive (the reference raises KinematicsError)."""


@kernel
def rotation_into(roll: float, pitch: float, yaw: float, R: np.ndarray) -> None:
    """R = Rz(yaw) Ry(pitch) Rx(roll), paper Eq. (1) (rad)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R[0, 0] = cy * cp
    R[0, 1] = cy * sp * sr - sy * cr
    R[0, 2] = cy * sp * cr + sy * sr
    R[1, 0] = sy * cp
    R[1, 1] = sy * sp * sr + cy * cr
    R[1, 2] = sy * sp * cr - cy * sr
    R[2, 0] = -sp
    R[2, 1] = cp * sr
    R[2, 2] = cp * cr


@kernel
def struts_into(base: np.ndarray, plate: np.ndarray, q: np.ndarray, R: np.ndarray,
                L: np.ndarray, s: np.ndarray, rb: np.ndarray) -> None:
    """Lengths L (6,) m, unit vectors s (3,6) and R b_i (3,6) at pose q with rotation R."""
    for i in range(6):
        for r in range(3):
            rb[r, i] = R[r, 0] * plate[0, i] + R[r, 1] * plate[1, i] + R[r, 2] * plate[2, i]
        x = rb[0, i] - base[0, i] + q[0]
        y = rb[1, i] - base[1, i] + q[1]
        z = rb[2, i] - base[2, i] + q[2]
        n = math.sqrt(x * x + y * y + z * z)
        L[i] = n
        s[0, i] = x / n
        s[1, i] = y / n
        s[2, i] = z / n


@kernel
def jacobian_cols_into(s: np.ndarray, rb: np.ndarray, J: np.ndarray) -> None:
    """J_p (6,6) of Eq. (10): column i = [s_i ; (R b_i) x s_i]."""
    for i in range(6):
        J[0, i] = s[0, i]
        J[1, i] = s[1, i]
        J[2, i] = s[2, i]
        J[3, i] = rb[1, i] * s[2, i] - rb[2, i] * s[1, i]
        J[4, i] = rb[2, i] * s[0, i] - rb[0, i] * s[2, i]
        J[5, i] = rb[0, i] * s[1, i] - rb[1, i] * s[0, i]


@kernel
def jacobian_into(base: np.ndarray, plate: np.ndarray, q: np.ndarray, J: np.ndarray,
                  R: np.ndarray, L: np.ndarray, s: np.ndarray, rb: np.ndarray) -> None:
    """J_p at pose q (m, rad); fills R, L, s, rb on the way."""
    rotation_into(q[3], q[4], q[5], R)
    struts_into(base, plate, q, R, L, s, rb)
    jacobian_cols_into(s, rb, J)


@kernel
def _length_jacobian_T(s: np.ndarray, rb: np.ndarray, q: np.ndarray, DT: np.ndarray) -> None:
    """(dL/dq)^T (6,6) = blockdiag(I3, T(euler)^T) J_p (rows: pose coordinates)."""
    cp, sp = math.cos(q[4]), math.sin(q[4])
    cy, sy = math.cos(q[5]), math.sin(q[5])
    for i in range(6):
        mx = rb[1, i] * s[2, i] - rb[2, i] * s[1, i]
        my = rb[2, i] * s[0, i] - rb[0, i] * s[2, i]
        mz = rb[0, i] * s[1, i] - rb[1, i] * s[0, i]
        DT[0, i] = s[0, i]
        DT[1, i] = s[1, i]
        DT[2, i] = s[2, i]
        DT[3, i] = cy * cp * mx + sy * cp * my - sp * mz
        DT[4, i] = -sy * mx + cy * my
        DT[5, i] = mz


@kernel
def _wrap(a: float) -> float:
    """a - 2 pi n, n the nearest integer (ties to even): math.remainder(a, 2 pi)."""
    two_pi = 2.0 * math.pi
    return a - two_pi * np.rint(a / two_pi)


@kernel
def _inf_norm(a: np.ndarray) -> float:
    best = 0.0
    for i in range(a.shape[0]):
        t = 0.0
        for j in range(a.shape[1]):
            t += abs(a[i, j])
        if t > best or t != t:
            best = t
    return best


@kernel
def forward_kinematics_into(base: np.ndarray, plate: np.ndarray, target: np.ndarray,
                            q: np.ndarray, tol_m: float, max_iter: int, cond_max: float,
                            work: np.ndarray, piv: np.ndarray) -> tuple[int, int, float, float]:
    """Newton-Raphson FK from the guess in `q` (overwritten by the iterate; m, rad).

    Returns (status FK_*, iterations, residual m, cond). `work` is an (8, 6, 6) float scratch,
    `piv` a (6,) int64 scratch. On FK_CONVERGED roll and yaw of `q` are wrapped to [-pi, pi];
    otherwise `q` holds the last iterate (the caller keeps its own guess).
    """
    for i in range(6):
        if not (target[i] > 0.0 and target[i] < math.inf):
            return FK_BAD_LENGTHS, 0, math.nan, math.nan
    R = work[0, :3, :3]
    L = work[1, 0]
    s = work[2, :3]
    rb = work[3, :3]
    DT = work[4]
    DT_inv = work[5]
    scratch = work[6]
    col = work[7, 0]
    residual = math.inf
    cond = math.nan
    have_inv = False
    it = 0
    for it in range(max_iter + 1):
        rotation_into(q[3], q[4], q[5], R)
        struts_into(base, plate, q, R, L, s, rb)
        previous = residual
        residual = 0.0
        for i in range(6):
            L[i] -= target[i]
            a = abs(L[i])
            if a > residual or a != a:
                residual = a
        if not math.isfinite(residual):
            return FK_NOT_CONVERGED, it, residual, cond
        if residual <= tol_m and it > 0:
            break
        if it == max_iter and residual > tol_m:
            return FK_NOT_CONVERGED, it, residual, cond
        if not have_inv or residual > 1e-2 * previous:
            _length_jacobian_T(s, rb, q, DT)
            if not inverse_into(DT, DT_inv, scratch, col, piv):
                return FK_SINGULAR, it, residual, math.inf
            have_inv = True
            cond = _inf_norm(DT) * _inf_norm(DT_inv)
            if not cond <= cond_max:
                return FK_SINGULAR, it, residual, cond
            if residual <= tol_m:
                break
        # q -= L @ DT_inv
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += L[i] * DT_inv[i, j]
            q[j] -= acc
    q[3] = _wrap(q[3])
    q[5] = _wrap(q[5])
    return FK_CONVERGED, it, residual, cond
