"""Stewart leg kinematics: inverse kinematics, the Jacobian J_p of paper Eq. (10), and
Newton-Raphson forward kinematics (DESIGN.md cycle step 4).

Pose q = (x, y, z, roll, pitch, yaw) of B in A (m, rad); twist nu = (v, omega) in A (m/s, rad/s).
Strut i: l_i = p + R b_i - a_i, L_i = |l_i|, s_i = l_i / L_i (docs/conventions.md).

J_p column i = [s_i ; (R b_i) x s_i], so the struts' wrench on the plate about B's origin is
J_p f and the strut rates are L_dot = J_p^T nu. Forward kinematics needs dL/dq, where q holds Euler
angles rather than an angular velocity: with omega = T(euler) euler_dot,
dL/dq = J_p^T @ blockdiag(I3, T(euler)).

FK runs 4x per 3 ms cycle: the hot path keeps struts as columns of (3,6) arrays so every numpy
call covers all six, uses scalar `math` for trigonometry, writes the cross product out (np.cross
costs more than the rest) and reuses the inverse it needs for the Newton step to get the
condition number (no SVD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from firmware.errors import KinematicsError
from firmware.geometry import LegGeometry
from firmware.rotation import rotation_matrix


class FkStatus(Enum):
    """Outcome of `forward_kinematics`."""

    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"
    SINGULAR = "singular"


@dataclass(frozen=True, eq=False)
class FkResult:
    """Forward-kinematics result. `pose` (6,) is None unless status is CONVERGED.

    iterations: Newton steps taken.  residual_m: max |L_i(q) - L_i| at the last iterate, m.
    cond: 1-norm condition number of dL/dq at the last iterate where it was evaluated (-),
    nan if not evaluated. (cond_1 is within a factor 6 of cond_2 for a 6x6 matrix.)
    """

    status: FkStatus
    pose: np.ndarray | None
    iterations: int
    residual_m: float
    cond: float = math.nan


def _struts(
    geom: LegGeometry, q: np.ndarray, R: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lengths (6,), units s (3,6), R b_i (3,6)) at pose q; columns are struts."""
    if R is None:
        R = rotation_matrix(q[3], q[4], q[5])
    rb = R @ geom.plate_cols
    struts = rb - geom.base_cols  # the paper's l_i, as columns
    struts += q[:3, None]
    lengths = np.sqrt((struts * struts).sum(axis=0))
    struts /= lengths
    return lengths, struts, rb


_ROLL_A = np.array([1, 2, 0])
_ROLL_B = np.array([2, 0, 1])


def _moment_arms(rb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Column-wise (R b_i) x s_i, (3,6) (np.cross is three times slower on these sizes)."""
    return rb[_ROLL_A] * s[_ROLL_B] - rb[_ROLL_B] * s[_ROLL_A]


def _as_pose(pose: np.ndarray) -> np.ndarray:
    q = np.asarray(pose, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"pose must have shape (6,), got {q.shape}")
    return q


def inverse_kinematics(geom: LegGeometry, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strut lengths L (6,) in m and unit vectors s (6,3) in A (row i = s_i) for a pose (m, rad)."""
    lengths, s, _ = _struts(geom, _as_pose(pose))
    return lengths, s.T


def jacobian(geom: LegGeometry, pose: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
    """J_p of paper Eq. (10), (6,6): column i = [s_i ; (R b_i) x s_i] (rows: -, then m).

    R: the pose's rotation matrix if the caller already has it (saves recomputing it).
    """
    _, s, rb = _struts(geom, _as_pose(pose), R)
    J = np.empty((6, 6))
    J[:3] = s
    J[3:] = _moment_arms(rb, s)
    return J


def strut_rates(J: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """L_dot = J_p^T nu, m/s, from the twist (v m/s, omega rad/s) in A."""
    return J.T @ np.asarray(twist, dtype=float)


def twist_from_strut_rates(J: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """nu = J_p^-T L_dot: the twist (v, omega) in A from strut rates in m/s.

    Raises `KinematicsError` if J_p is singular.
    """
    try:
        return np.linalg.solve(J.T, np.asarray(rates, dtype=float))
    except np.linalg.LinAlgError as e:
        raise KinematicsError("strut Jacobian is singular; twist undefined") from e


def length_jacobian(geom: LegGeometry, pose: np.ndarray) -> np.ndarray:
    """dL/dq, (6,6) = J_p^T @ blockdiag(I3, T(euler)) (q with Euler angles, rad)."""
    q = _as_pose(pose)
    _, s, rb = _struts(geom, q)
    return _length_jacobian_T(s, rb, q).T


def _length_jacobian_T(s: np.ndarray, rb: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(dL/dq)^T, (6,6): rows are the pose coordinates, columns the struts."""
    cp, sp = math.cos(q[4]), math.sin(q[4])
    cy, sy = math.cos(q[5]), math.sin(q[5])
    # T(euler)^T of firmware.rotation.euler_rate_matrix, written out
    Tt = np.array([[cy * cp, sy * cp, -sp], [-sy, cy, 0.0], [0.0, 0.0, 1.0]])
    DT = np.empty((6, 6))
    DT[:3] = s
    np.matmul(Tt, _moment_arms(rb, s), out=DT[3:])
    return DT


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def forward_kinematics(
    geom: LegGeometry,
    lengths: np.ndarray,
    guess: np.ndarray,
    *,
    tol_m: float = 1e-10,
    max_iter: int = 30,
    cond_max: float = 1e8,
) -> FkResult:
    """Pose (m, rad) from six strut lengths (m) by Newton-Raphson on L(q) = lengths.

    Warm-started from `guess` (the last pose). Converged when max |L_i(q) - L_i| <= tol_m.
    Newton's step solves dL/dq dq = L(q) - lengths. At every iterate where a step is taken (and
    at the guess if it already fits), the 1-norm condition number of dL/dq is checked: above
    cond_max, or exactly singular, the status is SINGULAR (there a tiny length error moves the pose
    a lot, so no pose is trustworthy). max_iter steps without convergence, or a non-finite
    iterate, give NOT_CONVERGED. Only CONVERGED carries a pose; roll and yaw are wrapped to
    [-pi, pi]. `cond` of the result is that of the last dL/dq evaluated (within the quadratic
    convergence zone it equals the solution's to many digits). While a step shrinks the residual
    at least 100-fold the previous inverse is reused (a chord step), else dL/dq is re-evaluated.

    Note the mirror solution (plate above the base) has the same lengths; a warm start keeps the
    solver on the hanging branch. Raises `KinematicsError` for non-finite or non-positive lengths.
    """
    target = np.asarray(lengths, dtype=float)
    if target.shape != (6,):
        raise ValueError(f"lengths must have shape (6,), got {target.shape}")
    if not (np.all(np.isfinite(target)) and target.min() > 0.0):
        raise KinematicsError(f"strut lengths must be finite and positive (got {target.tolist()})")
    q = np.array(guess, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ValueError("guess must be a finite pose of shape (6,)")
    residual = math.inf
    cond = math.nan
    DT_inv = None
    for it in range(max_iter + 1):
        L, s, rb = _struts(geom, q)
        L -= target
        previous, residual = residual, float(np.abs(L).max())
        if not math.isfinite(residual):
            return FkResult(FkStatus.NOT_CONVERGED, None, it, residual, cond)
        if residual <= tol_m and it > 0:
            break
        if it == max_iter and residual > tol_m:
            return FkResult(FkStatus.NOT_CONVERGED, None, it, residual, cond)
        # Reuse the last inverse while it still shrinks the residual 100-fold per step (near the
        # solution the Jacobian hardly changes): saves a Jacobian and an inverse per solve
        if DT_inv is None or residual > 1e-2 * previous:
            DT = _length_jacobian_T(s, rb, q)
            try:
                DT_inv = np.linalg.inv(DT)
            except np.linalg.LinAlgError:
                return FkResult(FkStatus.SINGULAR, None, it, residual, math.inf)
            # 1-norm condition number of dL/dq (= inf-norm one of its transpose) from the
            # inverse the step needs anyway: two reductions instead of an SVD
            cond = float(np.abs(DT).sum(axis=1).max() * np.abs(DT_inv).sum(axis=1).max())
            if not cond <= cond_max:
                return FkResult(FkStatus.SINGULAR, None, it, residual, cond)
            if residual <= tol_m:
                break  # the guess already fits; its conditioning was checked above
        q -= L @ DT_inv  # dq = (dL/dq)^-1 r = r @ (DT)^-1
    q[3] = _wrap(q[3])
    q[5] = _wrap(q[5])
    return FkResult(FkStatus.CONVERGED, q, it, residual, cond)
