"""Compiled prediction model: Eq. (11) linearised at the estimate, its exact zero-order hold.

Reference: firmware/model.py (`continuous_model`, `with_actuator_lag`, `discretize`), which
exponentiates the augmented (nx+7)x(nx+7) matrix with a general Pade `expm`. Here the structure
is used instead (docs/controllers.md "Discretisation"): with x = [p, ε, v, ω, f],

    ṗ = v,  ε̇ = T⁻¹ ω,  v̇ = K_v f + g_v,  ω̇ = W ω + K_ω f + g_ω,  ḟ = -k f + k u - k f₀

(W = -I_A⁻¹ [ω]× I_A, K = M_p⁻¹ J_p, k = 1/τ, f₀ the pretension; without the lag model u
drives the twist directly; on the robot K and g also carry the body's share, `body_share_into`).
The state matrix is block triangular: the drives' block is -k I,
exponentiated in closed form (e^{-kh}); the rigid block is [[0, U], [0, W]] with W nonzero only
on ω, so e^{W s} = Σ Wⁿ sⁿ/n! is a 3x3 series, and every integral of the hold reduces to the
scalars bₙ = h^{n+1}/(n+1)! and aₙ = ∫₀ʰ (h-s)ⁿ/n! e^{-ks} ds = h^{n+1} φ_{n+1}(-kh)
(φ_j the exponential-integral functions). The series stops once (|W|₁ h)ⁿ/n! < 1e-18 (at the
robot's rates |W| h < 0.01: 5-6 terms), so the result is exact to rounding; tested against the
reference `discretize` to 1e-11 relative, over random poses, twists and periods.
"""

from __future__ import annotations

import math

import numpy as np

from firmware.kernels.jit import kernel
from firmware.kernels.kinematics import jacobian_into

SERIES_TOL = 1e-18
"""The W series stops when its next term's 1-norm bound falls below this (relative to 1)."""
MAX_TERMS = 30
"""Cap on the W series (reached only for |W| h > ~5, far outside any control period)."""


@kernel
def linearise_into(base: np.ndarray, plate_cols: np.ndarray, mass: float, inertia: np.ndarray,
                   inertia_inv: np.ndarray, pose: np.ndarray, twist: np.ndarray,
                   wrench: np.ndarray, gravity: np.ndarray, J: np.ndarray, Tinv: np.ndarray,
                   W: np.ndarray, K: np.ndarray, g: np.ndarray, work: np.ndarray) -> bool:
    """The blocks of Eq. (11) at (pose, twist): J_p, T⁻¹, W, K = M_p⁻¹ J_p, g = M_p⁻¹ (w_g + w).

    wrench: external wrench on the plate in A (N, N m; zeros for none). work: (8, 6, 6) scratch.
    False at gimbal lock (|cos pitch| < 1e-12), where the Euler rates are undefined.
    """
    R = work[0, :3, :3]
    jacobian_into(base, plate_cols, pose, J, R, work[1, 0], work[2, :3], work[3, :3])
    cp, sp = math.cos(pose[4]), math.sin(pose[4])
    if abs(cp) < 1e-12:
        return False
    cy, sy = math.cos(pose[5]), math.sin(pose[5])
    Tinv[0, 0] = cy / cp
    Tinv[0, 1] = sy / cp
    Tinv[0, 2] = 0.0
    Tinv[1, 0] = -sy
    Tinv[1, 1] = cy
    Tinv[1, 2] = 0.0
    Tinv[2, 0] = cy * sp / cp
    Tinv[2, 1] = sy * sp / cp
    Tinv[2, 2] = 1.0
    IA = work[4, :3, :3]
    IAi = work[5, :3, :3]
    tmp = work[6, :3, :3]
    _sandwich(R, inertia, IA, tmp)
    _sandwich(R, inertia_inv, IAi, tmp)
    wx, wy, wz = twist[3], twist[4], twist[5]
    # S = [ω]x I_A, W = -I_A⁻¹ S
    for j in range(3):
        tmp[0, j] = -wz * IA[1, j] + wy * IA[2, j]
        tmp[1, j] = wz * IA[0, j] - wx * IA[2, j]
        tmp[2, j] = -wy * IA[0, j] + wx * IA[1, j]
    for i in range(3):
        for j in range(3):
            W[i, j] = -(IAi[i, 0] * tmp[0, j] + IAi[i, 1] * tmp[1, j] + IAi[i, 2] * tmp[2, j])
    inv_m = 1.0 / mass
    for j in range(6):
        for r in range(3):
            K[r, j] = inv_m * J[r, j]
            K[3 + r, j] = IAi[r, 0] * J[3, j] + IAi[r, 1] * J[4, j] + IAi[r, 2] * J[5, j]
    for r in range(3):
        g[r] = inv_m * (mass * gravity[r] + wrench[r])
    for r in range(3):
        g[3 + r] = IAi[r, 0] * wrench[3] + IAi[r, 1] * wrench[4] + IAi[r, 2] * wrench[5]
    return True


@kernel
def body_share_into(body: np.ndarray, pose: np.ndarray, J: np.ndarray, forces: np.ndarray,
                    K: np.ndarray, g: np.ndarray, L: np.ndarray, jf: np.ndarray) -> None:
    """The body's share of the plate's acceleration in A: K += s Λ⁻¹ J, g -= s Λ⁻¹ J f_m.

    body: [mass kg, Ixx, Iyy, Izz kg m², base_z m, share s]; Λ⁻¹ = Xᵀ M_b⁻¹ X at
    r = p + (0, 0, base_z) (reference: firmware/dynamics.py `base_compliance`, firmware/model.py
    `BaseBody`). L: (6, 6) scratch; jf: (6,) scratch.
    """
    s = body[5]
    im = 1.0 / body[0]
    rx, ry, rz = pose[0], pose[1], pose[2] + body[4]
    # blocks [[im I + Sᵀ Ii S, Sᵀ Ii], [Ii S, Ii]] with S = [r]x and Ii = diag(1 / I)
    for i in range(3):
        for j in range(3):
            acc = im if i == j else 0.0
            for k in range(3):
                acc += _skew(rx, ry, rz, k, i) * _skew(rx, ry, rz, k, j) / body[1 + k]
            L[i, j] = acc
            L[3 + i, j] = _skew(rx, ry, rz, i, j) / body[1 + i]
            L[j, 3 + i] = L[3 + i, j]
            L[3 + i, 3 + j] = 1.0 / body[1 + i] if i == j else 0.0
    for r in range(6):
        acc = 0.0
        for j in range(6):
            acc += J[r, j] * forces[j]
        jf[r] = acc
    for r in range(6):
        gf = 0.0
        for k in range(6):
            gf += L[r, k] * jf[k]
        g[r] -= s * gf
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += L[r, k] * J[k, j]
            K[r, j] += s * acc


@kernel
def _skew(x: float, y: float, z: float, i: int, j: int) -> float:
    """Entry (i, j) of [r]x for r = (x, y, z)."""
    if i == j:
        return 0.0
    if i == 0:
        return -z if j == 1 else y
    if i == 1:
        return z if j == 0 else -x
    return -y if j == 0 else x


@kernel
def _sandwich(R: np.ndarray, M: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> None:
    """out = R M Rᵀ (3x3)."""
    for i in range(3):
        for j in range(3):
            tmp[i, j] = R[i, 0] * M[0, j] + R[i, 1] * M[1, j] + R[i, 2] * M[2, j]
    for i in range(3):
        for j in range(3):
            out[i, j] = tmp[i, 0] * R[j, 0] + tmp[i, 1] * R[j, 1] + tmp[i, 2] * R[j, 2]


@kernel
def phi_into(z: float, phi: np.ndarray) -> None:
    """φ_j(z) = Σ_i zⁱ/(i+j)! for j = 0..len(phi)-1 (φ_0 = eᶻ, φ_1 = (eᶻ-1)/z, …).

    |z| ≤ 8: the power series (its cancellation costs at most e⁸·eps relative for φ_1, and
    less for higher j); beyond: the recurrence φ_{j+1} = (φ_j - 1/j!)/z, stable for |z| > j.
    """
    n = phi.shape[0]
    if abs(z) <= 8.0:
        for j in range(n):
            term = 1.0
            for m in range(2, j + 1):
                term /= m
            total = term
            i = 0
            while i < 200:
                i += 1
                term *= z / (i + j)
                total += term
                if abs(term) <= 1e-18 * abs(total):
                    break
            phi[j] = total
    else:
        phi[0] = math.exp(z)
        fact = 1.0
        for j in range(1, n):
            phi[j] = (phi[j - 1] - 1.0 / fact) / z
            fact *= j


@kernel
def discretise_into(Tinv: np.ndarray, W: np.ndarray, K: np.ndarray, g: np.ndarray,
                    k: float, f0: float, h: float, Ad: np.ndarray, Bd: np.ndarray,
                    cd: np.ndarray, work: np.ndarray, phi: np.ndarray) -> None:
    """Exact zero-order hold over h seconds of the model of the module docstring.

    Ad (nx, nx), Bd (nx, 6), cd (nx,) with nx = 18 (lag model: k = 1/τ > 0 and pretension f0 N)
    or 12 (k ignored, u is the strut force). work: (12, 3, 6) scratch; phi: (MAX_TERMS + 3,).
    """
    nx = Ad.shape[0]
    lag = nx == 18
    wn = 0.0  # |W|_1 h
    for j in range(3):
        c = abs(W[0, j]) + abs(W[1, j]) + abs(W[2, j])
        if c > wn:
            wn = c
    wn *= h
    n_terms = 1
    bound = 1.0
    while n_terms < MAX_TERMS:
        bound *= wn / n_terms
        if bound < SERIES_TOL:
            break
        n_terms += 1
    if lag:
        phi_into(-k * h, phi[: n_terms + 2])
    Wp = work[0, :, :3]  # Wⁿ
    nxt = work[1, :, :3]
    E0 = work[2, :, :3]
    E1 = work[3, :, :3]
    E2 = work[4, :, :3]
    A0 = work[5, :, :3]
    A1 = work[6, :, :3]
    for i in range(3):
        for j in range(3):
            v = 1.0 if i == j else 0.0
            Wp[i, j] = v
            E0[i, j] = 0.0
            E1[i, j] = 0.0
            E2[i, j] = 0.0
            A0[i, j] = 0.0
            A1[i, j] = 0.0
    c0 = 1.0  # hⁿ/n!
    hp = h  # h^{n+1}
    for n in range(n_terms):
        c1 = c0 * h / (n + 1)
        c2 = c1 * h / (n + 2)
        a_n = hp * phi[n + 1] if lag else 0.0
        a_n1 = hp * h * phi[n + 2] if lag else 0.0
        for i in range(3):
            for j in range(3):
                w = Wp[i, j]
                E0[i, j] += c0 * w
                E1[i, j] += c1 * w
                E2[i, j] += c2 * w
                A0[i, j] += a_n * w
                A1[i, j] += a_n1 * w
        for i in range(3):
            for j in range(3):
                nxt[i, j] = Wp[i, 0] * W[0, j] + Wp[i, 1] * W[1, j] + Wp[i, 2] * W[2, j]
        for i in range(3):
            for j in range(3):
                Wp[i, j] = nxt[i, j]
        c0 = c1
        hp *= h
    # scalar (v-part) coefficients: W = 0 there
    a0 = h * phi[1] if lag else 0.0
    a1 = h * h * phi[2] if lag else 0.0
    e = math.exp(-k * h) if lag else 0.0
    h2 = 0.5 * h * h
    # ω-rows: MB = E1 - A0 (input), MBp = E2 - A1 (input, ε rows through T⁻¹)
    MB = work[7, :, :3]
    MBp = work[8, :, :3]
    for i in range(3):
        for j in range(3):
            MB[i, j] = E1[i, j] - A0[i, j]
            MBp[i, j] = E2[i, j] - A1[i, j]
    TE1 = work[9, :, :3]
    _mm33(Tinv, E1, TE1)
    for i in range(nx):
        for j in range(nx):
            Ad[i, j] = 0.0
        for j in range(6):
            Bd[i, j] = 0.0
        cd[i] = 0.0
    for i in range(3):
        Ad[i, i] = 1.0
        Ad[3 + i, 3 + i] = 1.0
        Ad[6 + i, 6 + i] = 1.0
        Ad[i, 6 + i] = h
        for j in range(3):
            Ad[3 + i, 9 + j] = TE1[i, j]
            Ad[9 + i, 9 + j] = E0[i, j]
    # 3x6 products of the ω-part matrices with K_ω (rows 3..5 of K)
    P_A0 = work[10]  # A0 K_ω (lag: Ad ω,f), later reused
    P_B = work[11]
    tmp = work[0]
    # Bd: ω rows (E1 - A0) K_ω, ε rows T⁻¹ (E2 - A1) K_ω; v rows (h - a0) K_v, p rows (h²/2 - a1)
    _mm3k(MB, K, P_B)
    for i in range(3):
        for j in range(6):
            Bd[9 + i, j] = P_B[i, j]
            Bd[6 + i, j] = (h - a0) * K[i, j]
            Bd[i, j] = (h2 - a1) * K[i, j]
    _mm3k(MBp, K, tmp)
    _mm36(Tinv, tmp, P_B)
    for i in range(3):
        for j in range(6):
            Bd[3 + i, j] = P_B[i, j]
    # cd: constant drift g and, with the lag, the pretension's share -(b - a) K f₀
    for i in range(3):
        koff_v = 0.0
        for j in range(6):
            koff_v += K[i, j]
        koff_v *= f0 if lag else 0.0
        cd[6 + i] = h * g[i] - (h - a0) * koff_v
        cd[i] = h2 * g[i] - (h2 - a1) * koff_v
    # ω rows: E1 g_ω - MB Koff_ω ; ε rows: T⁻¹ (E2 g_ω - MBp Koff_ω)
    gw = work[9, 0, 3:6]
    ko = work[9, 1, 3:6]
    for r in range(3):
        s = 0.0
        for j in range(6):
            s += K[3 + r, j]
        ko[r] = s * f0 if lag else 0.0
    for i in range(3):
        cd[9 + i] = (E1[i, 0] * g[3] + E1[i, 1] * g[4] + E1[i, 2] * g[5]
                     - MB[i, 0] * ko[0] - MB[i, 1] * ko[1] - MB[i, 2] * ko[2])
        gw[i] = (E2[i, 0] * g[3] + E2[i, 1] * g[4] + E2[i, 2] * g[5]
                 - MBp[i, 0] * ko[0] - MBp[i, 1] * ko[1] - MBp[i, 2] * ko[2])
    for i in range(3):
        cd[3 + i] = Tinv[i, 0] * gw[0] + Tinv[i, 1] * gw[1] + Tinv[i, 2] * gw[2]
    if not lag:
        return
    _mm3k(A0, K, P_A0)
    for i in range(3):
        for j in range(6):
            Ad[6 + i, 12 + j] = a0 * K[i, j]
            Ad[i, 12 + j] = a1 * K[i, j]
            Ad[9 + i, 12 + j] = P_A0[i, j]
    _mm3k(A1, K, tmp)
    _mm36(Tinv, tmp, P_A0)
    for i in range(3):
        for j in range(6):
            Ad[3 + i, 12 + j] = P_A0[i, j]
    for i in range(6):
        Ad[12 + i, 12 + i] = e
        Bd[12 + i, i] = 1.0 - e
        cd[12 + i] = -(1.0 - e) * f0


@kernel
def _mm33(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@kernel
def _mm3k(A: np.ndarray, K: np.ndarray, out: np.ndarray) -> None:
    """out (3,6) = A (3,3) @ K[3:6] (the ω rows of K)."""
    for i in range(3):
        for j in range(6):
            out[i, j] = A[i, 0] * K[3, j] + A[i, 1] * K[4, j] + A[i, 2] * K[5, j]


@kernel
def _mm36(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out (3,6) = A (3,3) @ B (3,6)."""
    for i in range(3):
        for j in range(6):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@kernel
def affine_step_into(Ad: np.ndarray, Bd: np.ndarray, cd: np.ndarray, x: np.ndarray,
                     u: np.ndarray, out: np.ndarray) -> None:
    """out = Ad x + Bd u + cd (out must not alias x)."""
    n = Ad.shape[0]
    for i in range(n):
        s = cd[i]
        for j in range(n):
            s += Ad[i, j] * x[j]
        for j in range(6):
            s += Bd[i, j] * u[j]
        out[i] = s


@kernel
def twist_preview_into(ext: np.ndarray, dt_s: float, z_offset: float,
                       correction: np.ndarray, out: np.ndarray) -> None:
    """MPC references (np, 12) from poses ext (np+2, 6) one period apart around y_1..y_Np:
    pose + Z offset + G/s correction, twist by central differences with ω = T(ε) ε̇ (Eq. 1's
    rate map at the reference's own angles). Reference: `LegController._preview_ref`."""
    n = out.shape[0]
    k = 0.5 / dt_s
    for i in range(n):
        for j in range(6):
            v = ext[i + 1, j]
            if j == 2:
                v += z_offset
            out[i, j] = v + correction[j]
        for j in range(3):
            out[i, 6 + j] = (ext[i + 2, j] - ext[i, j]) * k
        r0 = (ext[i + 2, 3] - ext[i, 3]) * k
        r1 = (ext[i + 2, 4] - ext[i, 4]) * k
        r2 = (ext[i + 2, 5] - ext[i, 5]) * k
        cp, sp = math.cos(ext[i + 1, 4]), math.sin(ext[i + 1, 4])
        cy, sy = math.cos(ext[i + 1, 5]), math.sin(ext[i + 1, 5])
        out[i, 9] = cy * cp * r0 - sy * r1
        out[i, 10] = sy * cp * r0 + cy * r1
        out[i, 11] = -sp * r0 + r2


LEG_WS = 8 * 36 + 12 * 18 + 3 * 9 + 6 * 6 + 6 + (MAX_TERMS + 3) + 18 * 18 + 18 * 6 + 18 + 18
"""Size of the scratch `ws` of `leg_model_into` (float64)."""


@kernel
def leg_model_into(base: np.ndarray, plate_cols: np.ndarray, inertia: np.ndarray,
                   inertia_inv: np.ndarray, consts: np.ndarray, pose: np.ndarray,
                   twist: np.ndarray, wrench: np.ndarray, strut_forces: np.ndarray,
                   u_prev: np.ndarray, J: np.ndarray, Ad: np.ndarray, Bd: np.ndarray,
                   cd: np.ndarray, x0: np.ndarray, ws: np.ndarray) -> bool:
    """One leg's prediction model for this cycle, in one call (fewer arguments to check):
    `linearise_into`, the holds over the period and the dead time (`discretise_into`), and
    x0 = the estimate propagated over the dead time with the previous command.

    consts: [mass kg, gravity x, y, z m/s², k 1/s (0: no lag model), pretension N, period s,
    dead time s, then the body (`body_share_into`; share 0: the inertial base)] (14,). ws:
    (LEG_WS,) scratch. False at gimbal lock.
    """
    nx = Ad.shape[0]
    o = 0
    work = ws[o:o + 288].reshape((8, 6, 6))
    o += 288
    dwork = ws[o:o + 216].reshape((12, 3, 6))
    o += 216
    Tinv = ws[o:o + 9].reshape((3, 3))
    o += 9
    W = ws[o:o + 9].reshape((3, 3))
    o += 9
    grav = ws[o:o + 3]
    o += 9
    K = ws[o:o + 36].reshape((6, 6))
    o += 36
    g = ws[o:o + 6]
    o += 6
    phi = ws[o:o + MAX_TERMS + 3]
    o += MAX_TERMS + 3
    Add = ws[o:o + nx * nx].reshape((nx, nx))
    o += 18 * 18
    Bdd = ws[o:o + nx * 6].reshape((nx, 6))
    o += 18 * 6
    cdd = ws[o:o + nx]
    o += 18
    x = ws[o:o + nx]
    grav[0] = consts[1]
    grav[1] = consts[2]
    grav[2] = consts[3]
    if not linearise_into(base, plate_cols, consts[0], inertia, inertia_inv, pose, twist,
                          wrench, grav, J, Tinv, W, K, g, work):
        return False
    if consts[13] > 0.0:
        body_share_into(consts[8:14], pose, J, strut_forces, K, g, work[7], work[6, 0])
    k, f0, period, delay = consts[4], consts[5], consts[6], consts[7]
    discretise_into(Tinv, W, K, g, k, f0, period, Ad, Bd, cd, dwork, phi)
    discretise_into(Tinv, W, K, g, k, f0, delay, Add, Bdd, cdd, dwork, phi)
    for i in range(6):
        x[i] = pose[i]
        x[6 + i] = twist[i]
    if nx == 18:
        for i in range(6):
            x[12 + i] = strut_forces[i]
    affine_step_into(Add, Bdd, cdd, x, u_prev, x0)
    return True
