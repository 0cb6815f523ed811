"""Compiled MPC condensing (Eq. 13 as a dense QP) and the QP data update.

Reference: firmware/mpc.py `Mpc._build_ref` (numpy), whose docstring gives the formulation:
free response and step responses from one product per horizon step, Θ and y_free gathered,
the scaled cost (½ ζᵀ P ζ + cᵀ ζ, divided by κ), the reachability test that picks the lean or
the full QP, the box and the input rows, and the soft output rows of the full QP.
"""

from __future__ import annotations

import math

import numpy as np

from firmware.kernels.jit import kernel

NU = 6


@kernel
def predict_into(Ad: np.ndarray, Bd: np.ndarray, cd: np.ndarray, x0: np.ndarray,
                 u_prev: np.ndarray, ny: int, Z: np.ndarray, theta: np.ndarray,
                 yfree: np.ndarray) -> None:
    """Free response y_free (nyr,) and Θ (nyr, nzu) over the horizon (mpc.py module doc).

    Z (np+1, nx, 1+NU) scratch: Z_i = [x_i, S_i] with x_i the free state, S_i = Σ_{k<i} Ad^k Bd.
    """
    n_p = Z.shape[0] - 1
    nx = Ad.shape[0]
    for r in range(nx):
        Z[0, r, 0] = x0[r]
        for j in range(NU):
            Z[0, r, 1 + j] = 0.0
    # seven sums per row, each over m in order (the reference's order, so bit for bit the same),
    # interleaved: independent chains instead of one long chain of dependent additions
    for i in range(n_p):
        for r in range(nx):
            d = cd[r]
            for j in range(NU):
                d += Bd[r, j] * u_prev[j]
            s0, s1, s2, s3 = d, Bd[r, 0], Bd[r, 1], Bd[r, 2]
            s4, s5, s6 = Bd[r, 3], Bd[r, 4], Bd[r, 5]
            for m in range(nx):
                a = Ad[r, m]
                s0 += a * Z[i, m, 0]
                s1 += a * Z[i, m, 1]
                s2 += a * Z[i, m, 2]
                s3 += a * Z[i, m, 3]
                s4 += a * Z[i, m, 4]
                s5 += a * Z[i, m, 5]
                s6 += a * Z[i, m, 6]
            Z[i + 1, r, 0] = s0
            Z[i + 1, r, 1] = s1
            Z[i + 1, r, 2] = s2
            Z[i + 1, r, 3] = s3
            Z[i + 1, r, 4] = s4
            Z[i + 1, r, 5] = s5
            Z[i + 1, r, 6] = s6
    nyr, nzu = theta.shape
    for r in range(nyr):
        i = r // ny
        yr = r % ny
        yfree[r] = Z[i + 1, yr, 0]
        for c in range(nzu):
            blk = i + 1 - c // NU
            theta[r, c] = Z[blk, yr, 1 + c % NU] if blk > 0 else 0.0


@kernel
def cost_terms(theta: np.ndarray, yfree: np.ndarray, y_ref: np.ndarray, sqrt_2q: np.ndarray,
               su: float, y_mid: np.ndarray, y_half: np.ndarray, ew: np.ndarray
               ) -> tuple[float, bool]:
    """ew = √(2Q) (y_free - y_ref); returns (const = ½|ew|², whether the full QP is needed).

    The full QP (σ and the output rows) is needed when some y_i can reach a workspace limit
    from the Δu box: |y_free - y_mid| + |Θ| su 1 > y_half.
    """
    nyr, nzu = theta.shape
    const = 0.0
    full = False
    for r in range(nyr):
        e = (yfree[r] - y_ref[r]) * sqrt_2q[r]
        ew[r] = e
        const += e * e
        reach = 0.0
        for c in range(nzu):
            reach += abs(theta[r, c])
        if abs(yfree[r] - y_mid[r]) + reach * su > y_half[r]:
            full = True
    return 0.5 * const, full


@kernel
def fill_qp(theta: np.ndarray, ew: np.ndarray, sqrt_2q: np.ndarray, su: float,
            r2: np.ndarray, u_prev: np.ndarray, umin_s: np.ndarray, umax_s: np.ndarray,
            dumin_s: float, dumax_s: float, span_lo: np.ndarray, span_hi: np.ndarray,
            P: np.ndarray, c: np.ndarray, x_l: np.ndarray, x_u: np.ndarray, h_l: np.ndarray,
            h_u: np.ndarray, work: np.ndarray) -> tuple[float, float]:
    """The Δu part of the QP: P_uu = (Θ_wᵀ Θ_w + R₂)/κ, c_u = Θ_wᵀ ew/κ, box, input rows.

    Θ_w = √(2Q) Θ su. `work` (nyr, nzu) scratch (holding Θ_wᵀ). Returns (κ, Σ u_prev/su) (the caller
    checks finiteness). Writes only the first nzu block of P, c, x_l, x_u and the first NU·(Nc-1)
    rows of h_l, h_u (the full QP's σ entries are set by `fill_output_rows`).
    """
    nyr, nzu = theta.shape
    wt = work.reshape((nzu, nyr))  # Θ_wᵀ in the scratch: the sums below run along a row
    for r in range(nyr):
        w = sqrt_2q[r] * su
        for k in range(nzu):
            wt[k, r] = theta[r, k] * w
    kappa = -math.inf
    for a in range(nzu):
        # four sums at a time, each over r in order (bit for bit the one-at-a-time form):
        # independent chains of additions instead of one
        b = a
        while b + 3 < nzu:
            s0 = s1 = s2 = s3 = 0.0
            for r in range(nyr):
                wa = wt[a, r]
                s0 += wa * wt[b, r]
                s1 += wa * wt[b + 1, r]
                s2 += wa * wt[b + 2, r]
                s3 += wa * wt[b + 3, r]
            P[a, b] = P[b, a] = s0
            P[a, b + 1] = P[b + 1, a] = s1
            P[a, b + 2] = P[b + 2, a] = s2
            P[a, b + 3] = P[b + 3, a] = s3
            b += 4
        while b < nzu:
            s0 = 0.0
            for r in range(nyr):
                s0 += wt[a, r] * wt[b, r]
            P[a, b] = P[b, a] = s0
            b += 1
        s = P[a, a] + r2[a]
        P[a, a] = s
        if s > kappa or s != s:
            kappa = s
    inv_k = 1.0 / kappa
    for a in range(nzu):
        for b in range(nzu):
            P[a, b] *= inv_k
        s = 0.0
        for r in range(nyr):
            s += wt[a, r] * ew[r]
        c[a] = s * inv_k
    ups_sum = 0.0
    n_rows = span_lo.shape[0]
    for j in range(NU):
        ups = u_prev[j] / su
        ups_sum += ups
        lo = umin_s[j] - ups
        hi = umax_s[j] - ups
        x_l[j] = min(max(lo, dumin_s), dumax_s)
        x_u[j] = min(max(hi, dumin_s), dumax_s)
        for k in range(n_rows):
            h_l[k * NU + j] = min(max(lo, span_lo[k]), span_hi[k])
            h_u[k * NU + j] = min(max(hi, span_lo[k]), span_hi[k])
    return kappa, ups_sum


@kernel
def fill_output_rows(theta: np.ndarray, yfree: np.ndarray, y_min: np.ndarray,
                     y_max: np.ndarray, su: float, s_sig: float, nr: int, P: np.ndarray,
                     G: np.ndarray, h_l: np.ndarray, h_u: np.ndarray) -> None:
    """σ's cost entry (1) and the 2·nyr soft output rows in units of s_σ (mpc.py)."""
    nyr, nzu = theta.shape
    P[nzu, nzu] = 1.0
    f = su / s_sig
    for r in range(nyr):
        for k in range(nzu):
            v = theta[r, k] * f
            G[nr + r, k] = v
            G[nr + nyr + r, k] = v
        h_u[nr + r] = (y_max[r] - yfree[r]) / s_sig
        h_l[nr + nyr + r] = (y_min[r] - yfree[r]) / s_sig


@kernel
def finish_into(zs: np.ndarray, P: np.ndarray, c: np.ndarray, su: float, u_prev: np.ndarray,
                u_min: np.ndarray, u_max: np.ndarray, plan: np.ndarray) -> float:
    """The scaled objective ½ ζᵀPζ + cᵀζ at piqp's solution, and the plan (nc, 6) N:
    u_k = u_prev + su Σ_{j≤k} ζ_j clipped into the input box (piqp meets it to its tolerance)."""
    n = zs.shape[0]
    obj = 0.0
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += P[a, b] * zs[b]
        obj += zs[a] * (0.5 * s + c[a])
    nc = plan.shape[0]
    for j in range(NU):
        acc = 0.0
        for k in range(nc):
            acc += zs[k * NU + j]
            u = u_prev[j] + acc * su
            plan[k, j] = min(max(u, u_min[j]), u_max[j])
    return obj


@kernel
def condense_into(Ad: np.ndarray, Bd: np.ndarray, cd: np.ndarray, x0: np.ndarray,
                  u_prev: np.ndarray, y_ref: np.ndarray, ny: int, sc: np.ndarray,
                  mv: np.ndarray, ws: np.ndarray, lP: np.ndarray, lc: np.ndarray,
                  lxl: np.ndarray, lxu: np.ndarray, lhl: np.ndarray, lhu: np.ndarray,
                  fP: np.ndarray, fc: np.ndarray, fG: np.ndarray, fxl: np.ndarray,
                  fxu: np.ndarray, fhl: np.ndarray, fhu: np.ndarray
                  ) -> tuple[float, bool, float, float, float]:
    """This cycle's QP in one call: `predict_into`, `cost_terms`, then `fill_qp` into the lean
    QP (l*) or, when an output limit is reachable, the full one (f*) with `fill_output_rows`.

    sc: [su, Δu_min/su, Δu_max/su, ρ]. mv (10, nyr): rows √(2Q), y_mid, y_half, y_min, y_max,
    then (leading entries) R₂ (nzu), u_min/su, u_max/su (6), span_lo, span_hi (Nc-1).
    ws: Z (np+1, nx, 1+NU), Θ (nyr, nzu), y_free (nyr), ew (nyr), Θ_w (nyr, nzu), flat.
    y_ref: (nyr,). Returns (const, full, κ, Σ u_prev/su, s_σ (0 if lean)).
    """
    nx = Ad.shape[0]
    nyr = mv.shape[1]
    nzu = lP.shape[0]
    n_p = nyr // ny
    nr = lhl.shape[0]
    o = 0
    Z = ws[o:o + (n_p + 1) * nx * (1 + NU)].reshape((n_p + 1, nx, 1 + NU))
    o += (n_p + 1) * nx * (1 + NU)
    theta = ws[o:o + nyr * nzu].reshape((nyr, nzu))
    o += nyr * nzu
    yfree = ws[o:o + nyr]
    o += nyr
    ew = ws[o:o + nyr]
    o += nyr
    thw = ws[o:o + nyr * nzu].reshape((nyr, nzu))
    predict_into(Ad, Bd, cd, x0, u_prev, ny, Z, theta, yfree)
    const, full = cost_terms(theta, yfree, y_ref, mv[0], sc[0], mv[1], mv[2], ew)
    su = sc[0]
    n_rows = nr // NU
    if full:
        kappa, ups = fill_qp(theta, ew, mv[0], su, mv[5, :nzu], u_prev, mv[6, :NU], mv[7, :NU],
                             sc[1], sc[2], mv[8, :n_rows], mv[9, :n_rows], fP, fc, fxl, fxu,
                             fhl, fhu, thw)
        s_sig = math.sqrt(kappa / (2.0 * sc[3]))
        fill_output_rows(theta, yfree, mv[3], mv[4], su, s_sig, nr, fP, fG, fhl, fhu)
    else:
        kappa, ups = fill_qp(theta, ew, mv[0], su, mv[5, :nzu], u_prev, mv[6, :NU], mv[7, :NU],
                             sc[1], sc[2], mv[8, :n_rows], mv[9, :n_rows], lP, lc, lxl, lxu,
                             lhl, lhu, thw)
        s_sig = 0.0
    return const, full, kappa, ups, s_sig
