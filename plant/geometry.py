"""The true robot's Stewart geometry and rotation helpers (the plant's own, independent of
firmware/).

Frames and signs are those of docs/conventions.md: leg base frame A (Z up), moving frame B, pose
`q = (x, y, z, roll, pitch, yaw)` of B in A with `R = Rz(yaw) Ry(pitch) Rx(roll)` (paper Eq. 1),
strut vector `l_i = p + R b_i - a_i` (paper Fig. 3 vector loop), unit vector `s_i` from base to
plate,
Jacobian column `[s_i ; (R b_i) x s_i]` (paper Eq. 10). Everything in SI (m, rad).
"""

from __future__ import annotations

import numpy as np

SMALL_ANGLE_T2 = 1e-4  # below this |phi|^2 Rodrigues uses its series (exact to 1e-10)


def joint_points(diameter_m: float, angles_rad: np.ndarray) -> np.ndarray:
    """Joint centres on a circle in the z = 0 plane of their frame, (6, 3) m."""
    r = 0.5 * diameter_m
    return np.stack(
        [r * np.cos(angles_rad), r * np.sin(angles_rad), np.zeros_like(angles_rad)], axis=1
    )


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """`R = Rz(yaw) @ Ry(pitch) @ Rx(roll)` (paper Eq. 1), (3, 3)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def euler_zyx(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of rotation matrices `r` (..., 3, 3), inverse of `rot_zyx`, rad."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0
_EPS_JK_I = np.ascontiguousarray(_LEVI_CIVITA.transpose(1, 2, 0).reshape(9, 3))
_EPS_I_JK = np.ascontiguousarray(_LEVI_CIVITA.reshape(3, 9))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis, with broadcasting.

    `(a x b)_i = eps_ijk a_j b_k` as one outer product and one 2-D matmul: on the tiny arrays of the
    substep this is ~4x cheaper than np.cross.
    """
    outer = a[..., :, None] * b[..., None, :]
    return (outer.reshape(-1, 9) @ _EPS_JK_I).reshape(outer.shape[:-1])


def cross_cols(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over axis -2 of (..., 3, m) arrays (vectors stored as columns)."""
    outer = a[..., :, None, :] * b[..., None, :, :]
    sh = outer.shape
    return _EPS_I_JK @ outer.reshape(*sh[:-3], 9, sh[-1])


def skew(w: np.ndarray) -> np.ndarray:
    """[w]x for one vector w (3,): skew(w) @ r = w x r."""
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotvec_matrix(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices of rotation vectors `phi` (n, 3) rad -> (n, 3, 3).

    `exp([phi]x) = I + a K + b K^2`, `a = sin t / t`, `b = (1 - cos t) / t^2`, t = |phi|. A substep
    turns a body by far less than 0.01 rad, where `a = 1 - t^2/6`, `b = 1/2 - t^2/24` are exact to
    1e-10 relative (the result stays orthonormal to ~1e-12 per step, which the periodic
    re-orthonormalisation removes); larger angles take the closed form. Used to advance an
    orientation by omega dt.
    """
    t2 = np.einsum("ij,ij->i", phi, phi)
    if t2.max() < SMALL_ANGLE_T2:
        a = 1.0 - t2 * (1.0 / 6.0)
        b = 0.5 - t2 * (1.0 / 24.0)
    else:
        t = np.sqrt(t2)
        safe = np.where(t > 0.0, t, 1.0)
        a = np.where(t > 0.0, np.sin(safe) / safe, 1.0)
        b = np.where(t > 0.0, (1.0 - np.cos(safe)) / (safe * safe), 0.5)
    k = (phi @ _SKEW_BASIS).reshape(-1, 3, 3)
    out = a[:, None, None] * k + b[:, None, None] * (k @ k)
    out += _I3
    return out


_SKEW_BASIS = np.zeros((3, 9))  # phi @ _SKEW_BASIS = [phi]x flattened row-major
for _j in range(3):
    for _i in range(3):
        for _k in range(3):
            _SKEW_BASIS[_j, 3 * _i + _k] = _LEVI_CIVITA[_i, _j, _k]
_I3 = np.eye(3)


def orthonormalize(r: np.ndarray) -> np.ndarray:
    """Nearest rotation (polar factor, via SVD) of each matrix in `r` (..., 3, 3): removes round-off
    drift.
    """
    u, _, vt = np.linalg.svd(r)
    return u @ vt


def strut_vectors(
    a: np.ndarray, b: np.ndarray, p: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Strut lengths L (6,), unit vectors s (6, 3) and plate lever arms R b (6, 3) for pose (p, R)
    of B in A.
    """
    rb = b @ r.T
    lvec = p + rb - a
    length = np.linalg.norm(lvec, axis=1)
    return length, lvec / length[:, None], rb


def jacobian(a: np.ndarray, b: np.ndarray, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """J_p (paper Eq. 10), (6, 6): column i = [s_i ; (R b_i) x s_i]. Strut forces f -> wrench J f on
    the plate.
    """
    _, s, rb = strut_vectors(a, b, p, r)
    return np.vstack([s.T, cross(rb, s).T])
