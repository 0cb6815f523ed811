"""Compiled estimator step: the Newton-Euler balance of Eq. (10) for the external wrench.

Reference: firmware/estimator.py `LegEstimator._update_ref` (numpy):

    w_ext = M_p a + C_p nu - ½ (J_p f_k + J_p f_{k-1}) - w_g,   a = (nu_k - nu_{k-1}) / T

then the first-order low-pass (factor alpha) of w_ext. Without a previous twist the balance is
the static one, w_ext = -J_p f - w_g, and the filter starts at it.
"""

from __future__ import annotations

import numpy as np

from firmware.kernels import kinematics as kk
from firmware.kernels.jit import kernel
from firmware.kernels.linalg import solve_into


@kernel
def wrench_update(J: np.ndarray, R: np.ndarray, mass: float, inertia: np.ndarray,
                  twist: np.ndarray, twist_prev: np.ndarray, have_prev: bool,
                  forces: np.ndarray, w_struts: np.ndarray, w_struts_prev: np.ndarray,
                  w_g: np.ndarray, dt_s: float, alpha: float, have_filter: bool,
                  wrench_f: np.ndarray, work: np.ndarray) -> None:
    """Update `wrench_f` (6,) N, N m in place; `w_struts` ← J f, `w_struts_prev` ← it after use,
    `twist_prev` ← twist. work: (3, 3, 3) scratch."""
    for r in range(6):
        s = 0.0
        for j in range(6):
            s += J[r, j] * forces[j]
        w_struts[r] = s
    IA = work[0]
    tmp = work[1]
    for i in range(3):
        for j in range(3):
            tmp[i, j] = R[i, 0] * inertia[0, j] + R[i, 1] * inertia[1, j] + R[i, 2] * inertia[2, j]
    for i in range(3):
        for j in range(3):
            IA[i, j] = tmp[i, 0] * R[j, 0] + tmp[i, 1] * R[j, 1] + tmp[i, 2] * R[j, 2]
    w = work[2, 0]
    w3 = work[2, 1]
    if have_prev:
        inv_dt = 1.0 / dt_s
        for r in range(3):
            w[r] = mass * (twist[r] - twist_prev[r]) * inv_dt
        # I_A a_ω + ω × (I_A ω)
        for r in range(3):
            acc = 0.0
            iw = 0.0
            for j in range(3):
                acc += IA[r, j] * (twist[3 + j] - twist_prev[3 + j]) * inv_dt
                iw += IA[r, j] * twist[3 + j]
            tmp[2, r] = iw
            w3[r] = acc
        ox, oy, oz = twist[3], twist[4], twist[5]
        w3[0] += oy * tmp[2, 2] - oz * tmp[2, 1]
        w3[1] += oz * tmp[2, 0] - ox * tmp[2, 2]
        w3[2] += ox * tmp[2, 1] - oy * tmp[2, 0]
        for r in range(6):
            m = w[r] if r < 3 else w3[r - 3]
            e = m - 0.5 * (w_struts[r] + w_struts_prev[r]) - w_g[r]
            if have_filter:
                wrench_f[r] = wrench_f[r] + alpha * (e - wrench_f[r])
            else:
                wrench_f[r] = e
    else:
        for r in range(6):
            e = -w_struts[r] - w_g[r]
            if have_filter:
                wrench_f[r] = wrench_f[r] + alpha * (e - wrench_f[r])
            else:
                wrench_f[r] = e
    for r in range(6):
        twist_prev[r] = twist[r]
        w_struts_prev[r] = w_struts[r]


EST_WS = 8 * 36 + 36 + 36 + 9 + 18 + 18 + 6 + 36 + 27 + 4 * 6
"""Size of the scratch `ws` of `estimate_into` (float64)."""


@kernel
def estimate_into(base: np.ndarray, plate_cols: np.ndarray, inertia: np.ndarray,
                  consts: np.ndarray, target: np.ndarray, velocities: np.ndarray,
                  forces: np.ndarray, guess: np.ndarray, pose: np.ndarray, twist: np.ndarray,
                  wrench_f: np.ndarray, w_g: np.ndarray, flags: np.ndarray, ws: np.ndarray,
                  piv: np.ndarray) -> tuple[int, int]:
    """One leg's estimate step in one call: FK from `guess` (updated on success), J_p, the
    twist J_p⁻ᵀ L̇, and `wrench_update`. Reference: `LegEstimator._update_ref`.

    consts: [tol m, max_iter, cond_max, mass kg, dt s, alpha]. flags: int64 [have_prev,
    have_filter] (updated). Returns (FK status, iterations); status FK_SINGULAR also when J_p
    is singular for the twist (iterations then -1). pose/twist/wrench_f are written only on
    success.
    """
    o = 0
    work = ws[o:o + 288].reshape((8, 6, 6))
    o += 288
    J = ws[o:o + 36].reshape((6, 6))
    o += 36
    JT = ws[o:o + 36].reshape((6, 6))
    o += 36
    R = ws[o:o + 9].reshape((3, 3))
    o += 9
    s = ws[o:o + 18].reshape((3, 6))
    o += 18
    rb = ws[o:o + 18].reshape((3, 6))
    o += 18
    L = ws[o:o + 6]
    o += 6
    lu = ws[o:o + 36].reshape((6, 6))
    o += 36
    w_work = ws[o:o + 27].reshape((3, 3, 3))
    o += 27
    q = ws[o:o + 6]
    o += 6
    w_struts = ws[o:o + 6]
    o += 6
    twist_prev = ws[o:o + 6]  # kept across calls (as is w_prev)
    o += 6
    w_prev = ws[o:o + 6]
    for i in range(6):
        q[i] = guess[i]
    st, it, _, _ = kk.forward_kinematics_into(base, plate_cols, target, q, consts[0],
                                              int(consts[1]), consts[2], work, piv)
    if st != kk.FK_CONVERGED:
        return st, it
    for i in range(6):
        guess[i] = q[i]
    kk.jacobian_into(base, plate_cols, q, J, R, L, s, rb)
    for i in range(6):
        for j in range(6):
            JT[i, j] = J[j, i]
    tw = work[0, 0]
    if not solve_into(JT, velocities, tw, lu, piv):
        return kk.FK_SINGULAR, -1
    for i in range(6):
        pose[i] = q[i]
        twist[i] = tw[i]
    wrench_update(J, R, consts[3], inertia, twist, twist_prev, flags[0] != 0, forces, w_struts,
                  w_prev, w_g, consts[4], consts[5], flags[1] != 0, wrench_f, w_work)
    flags[0] = 1
    flags[1] = 1
    return st, it


@kernel
def estimate_legs_into(base: np.ndarray, plate_cols: np.ndarray, inertia: np.ndarray,
                       consts: np.ndarray, readings: np.ndarray, ok: np.ndarray,
                       guess: np.ndarray, pose: np.ndarray, twist: np.ndarray,
                       wrench_f: np.ndarray, w_g: np.ndarray, flags: np.ndarray, ws: np.ndarray,
                       piv: np.ndarray, status: np.ndarray) -> int:
    """Every leg's `estimate_into` in one call, leg i on row i of each stacked array.

    readings: (n, 3, 6) strut lengths m, velocities m/s, forces N per leg. ok: (n,) bool, a
    leg whose sensors are not all valid is skipped (status row untouched). status: (n, 2)
    int64 ← (FK status, iterations) of each leg stepped. The other arrays are `estimate_into`'s,
    stacked along a leading leg axis. Returns the first leg whose step is an error (lengths
    not finite and positive, or J_p singular for the twist: the legs after it are not stepped,
    as a caller raising there would not), else n. Reference: `estimate_into` leg by leg.
    """
    n = ok.shape[0]
    for i in range(n):
        if ok[i]:
            st, it = estimate_into(base[i], plate_cols[i], inertia[i], consts[i], readings[i, 0],
                                   readings[i, 1], readings[i, 2], guess[i], pose[i], twist[i],
                                   wrench_f[i], w_g[i], flags[i], ws[i], piv[i])
            status[i, 0] = st
            status[i, 1] = it
            if st == kk.FK_BAD_LENGTHS or it < 0:
                return i
    return n
