"""Newton-Euler dynamics of the moving plate, paper Eqs. (2)-(10).

Struts are massless two-force members (paper Sec. 2.2), so the plate alone carries inertia. In
frame A, about B's origin (the plate's centre of mass):

    M_p(R) nu_dot + C_p(R, omega) nu = J_p f + w_g + w_ext                          (Eq. 10)

    M_p = blockdiag(m_p I3, R I_p R^T)          kg, kg m^2            (Eq. 10, from Eqs. 2, 9)
    C_p = blockdiag(0, skew(omega) R I_p R^T)   kg m^2/s: gyroscopic term omega x (I omega)
    J_p f                                       strut wrench, f_i > 0 pushes (N, N m)
    w_g = [m_p g ; 0]                           gravity wrench, N (no moment: CoM at B's origin)
    w_ext                                       e.g. the ground on the wheel, `wheel_contact_wrench`

Deviation from the paper's printed Eq. (10): it writes the gravity term as
J_p^-1 G_p [0_{3x1}; m_p g] with G_p = [[0, E3], [0, 0]] added to a stack of force *vectors*
^A f_i (18 rows against a 6x6 J_p). The evident intent, used here, is that f holds the six scalar
strut forces (the paper's own "A f_i = A s_i f_i" before Eq. 9) and that G_p only moves m_p g into
the force rows: G_p [0; m_p g] = [m_p g; 0] = w_g, so M^-1 J (f + J^-1 w_g) = M^-1 (J f + w_g).
We keep w_g (and w_ext) as a wrench instead of folding them into the inputs.

The leg base is not inertial on the robot: frame A is fixed to the body, which the strut
wrench's reaction -J_p f (about B's origin) accelerates too. `base_compliance` is the body's
share (deviation from the paper's rig, whose base is the ground): treated as a free rigid body
over the prediction horizon, the body's acceleration at the point coincident with B is
Lambda^-1 (-J_p f), so the plate's acceleration *relative to A* gains Lambda^-1 J_p f on top of
M_p^-1 J_p f (firmware/model.py `continuous_model`, docs/controllers.md "The body's share").

Units: m, kg, N, N m, s; twist nu = (v m/s, omega rad/s) and accelerations (m/s^2, rad/s^2) in A.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from firmware.errors import KinematicsError
from firmware.geometry import LegGeometry, PlateParams
from firmware.kinematics import jacobian
from firmware.rotation import rotation_matrix, skew

GRAVITY_A = (0.0, 0.0, -9.81)
"""Gravity in frame A with the body level, m/s^2 (docs/conventions.md)."""


def mass_matrix(plate: PlateParams, R: np.ndarray) -> np.ndarray:
    """M_p of Eq. (10): blockdiag(m_p I3, R I_p R^T), (6,6), kg and kg m^2."""
    M = np.zeros((6, 6))
    M[0, 0] = M[1, 1] = M[2, 2] = plate.mass_kg
    M[3:, 3:] = R @ plate.inertia @ R.T
    return M


def coriolis_matrix(plate: PlateParams, R: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """C_p of Eq. (10): blockdiag(0, skew(omega) R I_p R^T), (6,6), kg m^2/s.

    C_p nu = [0; omega x (I_A omega)], the gyroscopic torque of Euler's equation (Eq. 3) in A.
    """
    C = np.zeros((6, 6))
    C[3:, 3:] = skew(omega) @ (R @ plate.inertia @ R.T)
    return C


def gravity_wrench(plate: PlateParams, gravity: Sequence[float] = GRAVITY_A) -> np.ndarray:
    """w_g = [m_p g; 0_3] (6,), N: the paper's G_p [0; m_p g] of Eq. (10). No moment: CoM at B."""
    w = np.zeros(6)
    w[:3] = plate.mass_kg * np.asarray(gravity, dtype=float)
    return w


def wheel_contact_wrench(force_A: np.ndarray, point_A: np.ndarray) -> np.ndarray:
    """[F; r x F] (6,), N and N m: a force F (in A) acting at r = R c_B, the contact point
    relative to B's origin expressed in A, reduced to a wrench about B's origin."""
    F = np.asarray(force_A, dtype=float)
    r = np.asarray(point_A, dtype=float)
    return np.concatenate([F, np.cross(r, F)])


def base_compliance(
    mass_kg: float, inertia_kgm2: Sequence[float], r_A: np.ndarray
) -> np.ndarray:
    """Lambda^-1 = X^T M_b^-1 X (6,6): the body's spatial acceleration at a point per wrench there.

    The body: mass_kg (kg), diagonal inertia about its CoM in A's axes (kg m^2; A is fixed to the
    body, so its axes are the body's); r_A (3,) m: the point (B's origin) relative to the body's
    CoM, in A. A wrench w about the point is X w = [F; tau + r x F] about the CoM, and the
    point's acceleration is [a + alpha x r; alpha] = X^T [a; alpha] (velocity terms neglected).
    Units: rows (m/s^2, rad/s^2) per column (N, N m).
    """
    X = np.eye(6)
    X[3:, :3] = skew(np.asarray(r_A, dtype=float))
    m_inv = np.diag([1.0 / mass_kg] * 3 + [1.0 / i for i in inertia_kgm2])
    return X.T @ m_inv @ X


def _bias(
    plate: PlateParams,
    R: np.ndarray,
    twist: np.ndarray,
    wrench_ext: np.ndarray | None,
    gravity: Sequence[float],
) -> np.ndarray:
    """w_g + w_ext - C_p nu (6,): everything but the struts and inertia."""
    nu = np.asarray(twist, dtype=float)
    omega = nu[3:]
    I_A = R @ plate.inertia @ R.T
    b = gravity_wrench(plate, gravity)
    b[3:] -= np.cross(omega, I_A @ omega)
    if wrench_ext is not None:
        b += np.asarray(wrench_ext, dtype=float)
    return b


def forward_dynamics(
    geom: LegGeometry,
    plate: PlateParams,
    pose: np.ndarray,
    twist: np.ndarray,
    forces: np.ndarray,
    wrench_ext: np.ndarray | None = None,
    gravity: Sequence[float] = GRAVITY_A,
) -> np.ndarray:
    """nu_dot = M_p^-1 (J_p f + w_g + w_ext - C_p nu), Eq. (10): (v_dot m/s^2, omega_dot rad/s^2).

    forces: six strut forces, N (f > 0 pushes). wrench_ext: (6,) about B's origin in A, or None.
    """
    q = np.asarray(pose, dtype=float)
    R = rotation_matrix(q[3], q[4], q[5])
    rhs = jacobian(geom, q, R) @ np.asarray(forces, dtype=float)
    rhs += _bias(plate, R, twist, wrench_ext, gravity)
    return np.linalg.solve(mass_matrix(plate, R), rhs)


def inverse_dynamics(
    geom: LegGeometry,
    plate: PlateParams,
    pose: np.ndarray,
    twist: np.ndarray,
    accel: np.ndarray,
    wrench_ext: np.ndarray | None = None,
    gravity: Sequence[float] = GRAVITY_A,
) -> np.ndarray:
    """Strut forces f = J_p^-1 (M_p nu_dot + C_p nu - w_g - w_ext), N, for accelerations (6,).

    Raises `KinematicsError` if J_p is singular at `pose` (no force set produces the accel).
    """
    q = np.asarray(pose, dtype=float)
    R = rotation_matrix(q[3], q[4], q[5])
    need = mass_matrix(plate, R) @ np.asarray(accel, dtype=float)
    need -= _bias(plate, R, twist, wrench_ext, gravity)
    try:
        return np.linalg.solve(jacobian(geom, q, R), need)
    except np.linalg.LinAlgError as e:
        raise KinematicsError("strut Jacobian is singular; inverse dynamics undefined") from e
