"""Compiled per-cycle path of one leg's MPC controller: what runs before piqp, what runs after it.

One control cycle of a leg (firmware/leg_controller.py `LegController.step`, MPC path) crosses
from Python into compiled code twice instead of a dozen times:

- `mpc_pre_into`: the reference at t_k with the outer loop's Z offset, the G/s integrator
  (firmware/gs.py), the MPC's reference preview (poses, or poses and twists), the prediction
  model with both holds and x0 over the dead time (`model.leg_model_into`, Eqs. 11-12) and the
  QP data update (`condense.condense_into`, Eq. 13), all on the caller's preallocated buffers;
- (piqp `update` + `solve` and the plan, firmware/mpc.py, stay where they are);
- `wrench_edits_into`: the hybrid force/position Z force law, the X/Y plate-force scale and the
  yaw-damping plate force (each u += J_p⁻¹ w, Eq. 10, clipped into the input box) and the
  anti-windup saturation flag.

Every step is the very arithmetic of its numpy reference, in the same order (elementwise
operations, 6-term dot products summed first to last as numpy's 1-D `@` does; `np.maximum` /
`np.minimum` semantics for the clips), so the compiled controller gives the reference's numbers
bit for bit where the reference uses them. The references: `GsModule.step`,
`LegController._preview`/`_preview_ref`, `_Linearisation.update` (itself tested against the
general-`expm` model), `Mpc._build_ref`, `LegController._z_force`, `_scale_xy_force`,
`_add_xy_force`, `_at_limit` (tests/firmware/kernels/test_control.py).
"""

from __future__ import annotations

import numpy as np

from firmware.kernels.condense import condense_into
from firmware.kernels.jit import inlined, kernel
from firmware.kernels.linalg import solve_into
from firmware.kernels.model import leg_model_into, twist_preview_into

PRE_OUT = 6
"""Length of `mpc_pre_into`'s `out`: [model ok, const, full, κ, Σ u_prev/su, s_σ]."""
EDIT_CONSTS = 11
"""Length of `wrench_edits_into`'s `fz`: [z m, ż m/s, dead time s, ė m/s, F_r N, k_z N/m,
b_z N s/m, m_p g N, z_ref m, lower and upper saturation thresholds N]."""


@kernel
def _np_max(a: float, b: float) -> float:
    """numpy's `maximum` of two floats: a NaN in either propagates, equal values give `b`
    (so max(0.0, -0.0) is -0.0, as numpy's)."""
    return a if (a > b or a != a) else b


@kernel
def _np_min(a: float, b: float) -> float:
    """numpy's `minimum` of two floats: a NaN in either propagates, equal values give `b`."""
    return a if (a < b or a != a) else b


@kernel
def gs_step_into(ref_now: np.ndarray, pose: np.ndarray, gain: np.ndarray, clamp: np.ndarray,
                 neg_clamp: np.ndarray, correction: np.ndarray) -> None:
    """G/s integral action (firmware/gs.py `GsModule.step`, unfrozen): with e = ref_now - pose,
    if every e is finite, correction = clip(correction + gain ∘ e, -clamp, clamp) (m|rad)."""
    for j in range(6):
        e = ref_now[j] - pose[j]
        if not np.isfinite(e):
            return
    for j in range(6):
        c = correction[j] + gain[j] * (ref_now[j] - pose[j])
        correction[j] = _np_min(_np_max(c, neg_clamp[j]), clamp[j])


@kernel
def pose_preview_into(ext: np.ndarray, z_offset: float, correction: np.ndarray,
                      out: np.ndarray) -> None:
    """MPC pose references (np, 6): the preview `ext` (np, 6) + Z offset + G/s correction
    (the reference: `LegController._preview`, outputs = pose)."""
    n = out.shape[0]
    for i in range(n):
        for j in range(6):
            v = ext[i, j]
            if j == 2:
                v += z_offset
            out[i, j] = v + correction[j]


@kernel
def mpc_pre_into(sample: np.ndarray, z_offset: float, freeze: bool, gs_gain: np.ndarray,
                 gs_clamp: np.ndarray, gs_neg_clamp: np.ndarray, gs_corr: np.ndarray,
                 ext: np.ndarray, dt_s: float, ref_now: np.ndarray, y_ref: np.ndarray,
                 base: np.ndarray, plate_cols: np.ndarray, inertia: np.ndarray,
                 inertia_inv: np.ndarray, consts: np.ndarray, pose: np.ndarray,
                 twist: np.ndarray, wrench: np.ndarray, strut_forces: np.ndarray,
                 u_prev: np.ndarray, J: np.ndarray, Ad: np.ndarray, Bd: np.ndarray,
                 cd: np.ndarray, x0: np.ndarray, lws: np.ndarray, ny: int, sc: np.ndarray,
                 mv: np.ndarray, cws: np.ndarray, lP: np.ndarray, lc: np.ndarray,
                 lxl: np.ndarray, lxu: np.ndarray, lhl: np.ndarray, lhu: np.ndarray,
                 fP: np.ndarray, fc: np.ndarray, fG: np.ndarray, fxl: np.ndarray,
                 fxu: np.ndarray, fhl: np.ndarray, fhu: np.ndarray, out: np.ndarray) -> None:
    """One leg's cycle up to piqp, in one call (module doc), into preallocated buffers.

    sample (6,): the reference pose at t_k (m, rad); z_offset (m): the outer loop's; freeze:
    hold the G/s integral (anti-windup); gs_*: `GsModule`'s gain row, clamps and state.
    ext: the reference preview, (np, 6) at t_k + delay + i·T (ny = 6) or (np+2, 6) one period
    earlier (ny = 12, twists by central differences); dt_s: the period, s. ref_now (6,) and
    y_ref (np, ny): out. The model's arguments (base … lws) as `model.leg_model_into`, the
    QP's (ny … fhu) as `condense.condense_into` (y_ref is its reference). out (PRE_OUT,): [1 if
    the model exists (0 at gimbal lock: nothing after the G/s step is filled), const, 1 if the
    full QP, κ, Σ u_prev/su, s_σ].
    """
    for j in range(6):
        ref_now[j] = sample[j]
    ref_now[2] += z_offset
    if not freeze:
        gs_step_into(ref_now, pose, gs_gain, gs_clamp, gs_neg_clamp, gs_corr)
    if ny == 6:
        pose_preview_into(ext, z_offset, gs_corr, y_ref)
    else:
        twist_preview_into(ext, dt_s, z_offset, gs_corr, y_ref)
    if not leg_model_into(base, plate_cols, inertia, inertia_inv, consts, pose, twist, wrench,
                          strut_forces, u_prev, J, Ad, Bd, cd, x0, lws):
        out[0] = 0.0
        return
    const, full, kappa, ups, s_sig = condense_into(
        Ad, Bd, cd, x0, u_prev, y_ref.reshape(-1), ny, sc, mv, cws, lP, lc, lxl, lxu, lhl, lhu,
        fP, fc, fG, fxl, fxu, fhl, fhu)
    out[0] = 1.0
    out[1] = const
    out[2] = 1.0 if full else 0.0
    out[3] = kappa
    out[4] = ups
    out[5] = s_sig


@inlined
def _dot6(a: np.ndarray, r: int, u: np.ndarray) -> float:
    """a[r] · u, summed first to last (numpy's 1-D `@` on six entries)."""
    s = 0.0
    for j in range(6):
        s += a[r, j] * u[j]
    return s


@kernel
def _apply_wrench(J: np.ndarray, u: np.ndarray, w: np.ndarray, lo: float, hi: float,
                  du: np.ndarray, lu: np.ndarray, piv: np.ndarray) -> bool:
    """u = clip(u + J_p⁻¹ w, lo, hi) in place; False (u untouched) if J_p is singular."""
    if not solve_into(J, w, du, lu, piv):
        return False
    for j in range(6):
        u[j] = _np_min(_np_max(u[j] + du[j], lo), hi)
    return True


@kernel
def wrench_edits_into(u: np.ndarray, J: np.ndarray, force_z: bool, scale_xy: bool,
                      xy_gain: np.ndarray, f_xy: np.ndarray, fz: np.ndarray, lo: float,
                      hi: float, w: np.ndarray, du: np.ndarray, lu: np.ndarray,
                      piv: np.ndarray) -> int:
    """The edits of the MPC's command u (6,) N in place (module doc), then the saturation flag.

    force_z: the Z force law (`LegController._z_force`; fz its constants, EDIT_CONSTS); scale_xy:
    X, Y plate force × xy_gain (2,); f_xy (2,) N added when not zero; lo, hi: the input box, N.
    Returns 1 if a strut is beyond the saturation thresholds (fz[9], fz[10]; a NaN: not), 0 if
    not, -1 if J_p is singular (u then as far as it got).
    """
    push = f_xy[0] != 0.0 or f_xy[1] != 0.0
    if force_z:
        z_dot = fz[1]
        z = fz[0] + z_dot * fz[2]
        f_d = fz[4] + fz[5] * (z - fz[8]) + fz[6] * (z_dot - fz[3])
        for j in range(6):
            w[j] = 0.0
        w[2] = (fz[7] - f_d) - _dot6(J, 2, u)
        if not _apply_wrench(J, u, w, lo, hi, du, lu, piv):
            return -1
    if scale_xy:
        for j in range(6):
            w[j] = 0.0
        w[0] = (xy_gain[0] - 1.0) * _dot6(J, 0, u)
        w[1] = (xy_gain[1] - 1.0) * _dot6(J, 1, u)
        if not _apply_wrench(J, u, w, lo, hi, du, lu, piv):
            return -1
    if push:
        for j in range(6):
            w[j] = 0.0
        w[0] = f_xy[0]
        w[1] = f_xy[1]
        if not _apply_wrench(J, u, w, lo, hi, du, lu, piv):
            return -1
    sat = False
    for j in range(6):
        if u[j] != u[j]:
            return 0  # numpy's max/min of a NaN is NaN: never beyond a threshold
        if u[j] >= fz[10] or u[j] <= fz[9]:
            sat = True
    return 1 if sat else 0
