"""Compiled plausibility rules of one cycle: every detector of `firmware.supervisor.SensorChecks`
fused into one call over legs × struts.

Reference: the detectors of firmware/supervision.py run one after the other by
`SensorChecks.update(compiled=False)` (the same IEEE operations in the same order, element by
element, so masks, run counts and residuals agree exactly; tests/firmware/kernels/
test_supervision.py holds them to it). Fifty small numpy calls per cycle cost ~1 µs each in
call overhead on 24 elements; one kernel does the arithmetic in a few µs.

State layout (rows of three preallocated blocks, `SensorChecks` binds the detectors' arrays to
them; n = 6 × legs):

- `F` float64 (F_ROWS, n): lengths, velocities, forces, commands (this cycle's inputs), the
  encoder-stuck detector's last length, the consistency detector's last length and velocity and
  its residual (m), the frozen-cell detector's last force, force tracking's prediction and
  residual (N);
- `N` int64 (I_ROWS, n): run and longest run of the stuck and frozen detectors, the debounce
  count, force tracking's run and longest run;
- `B` bool (B_ROWS, n): valid, commanded, judged (valid and commanded), the masks of the five
  detectors, the consistency detector's last valid, suspect;
- `hist` (delay + 1, n): force tracking's ring of commands; `c`: the float constants (C_*);
  `s`: the int scalars (S_*: primed flags, ring slots, settling, forcing, the cycle counts).

Returns the bit mask of the rules that fired (FIRED_*): encoder stuck, length and velocity
disagreeing (debounced), load cell frozen, force not following (only while forcing).
"""

from __future__ import annotations

import numpy as np

from firmware.kernels.jit import kernel

# F rows
F_L, F_V, F_F, F_U, F_S_PREV, F_C_L, F_C_V, F_C_RES, F_Z_PREV, F_T_PRED, F_T_RES = range(11)
F_ROWS = 11
# I rows
I_S_RUN, I_S_MAX, I_D_COUNT, I_Z_RUN, I_Z_MAX, I_T_RUN, I_T_MAX = range(7)
I_ROWS = 7
# B rows
(B_VALID, B_CMD, B_JUDGED, B_S_BAD, B_C_BAD, B_C_WAS, B_D_OUT, B_Z_BAD, B_T_BAD,
 B_SUSPECT) = range(10)
B_ROWS = 10
# float constants
C_S_HALF_Q, C_S_ARM, C_C_HALF_T, C_C_TOL, C_Z_HALF_Q, C_T_ALPHA, C_T_TOL_N, C_T_TOL_REL = range(8)
C_LEN = 8
# int scalars
(S_S_PRIMED, S_C_PRIMED, S_Z_PRIMED, S_FORCING, S_T_NEW, S_T_OLD, S_T_SETTLING, S_S_CYCLES,
 S_D_CYCLES, S_Z_CYCLES, S_T_CYCLES) = range(11)
S_LEN = 11
FIRED_STUCK, FIRED_DISAGREE, FIRED_FROZEN, FIRED_FORCE = 1, 2, 4, 8


@kernel
def sensor_checks_into(F: np.ndarray, N: np.ndarray, B: np.ndarray, hist: np.ndarray,
                       c: np.ndarray, s: np.ndarray, leg_suspect: np.ndarray) -> int:
    """One cycle of every rule (module doc); updates the state in place, returns FIRED_* bits."""
    n = F.shape[1]
    fired = 0
    forcing = s[S_FORCING] != 0
    settling = s[S_T_SETTLING] != 0
    t_new, t_old = s[S_T_NEW], s[S_T_OLD]
    for k in range(n):
        valid = B[B_VALID, k]
        x_l, x_v, x_f = F[F_L, k], F[F_V, k], F[F_F, k]
        # StuckSignal on the encoder, armed by the drive's velocity signal on a forced strut
        if s[S_S_PRIMED] != 0:
            armed = forcing and B[B_CMD, k] and abs(x_v) >= c[C_S_ARM]
            hit = abs(x_l - F[F_S_PREV, k]) < c[C_S_HALF_Q] and armed
            if valid:
                N[I_S_RUN, k] = N[I_S_RUN, k] + 1 if hit else 0
            if N[I_S_RUN, k] > N[I_S_MAX, k]:
                N[I_S_MAX, k] = N[I_S_RUN, k]
        if valid:
            F[F_S_PREV, k] = x_l
        s_bad = N[I_S_RUN, k] >= s[S_S_CYCLES]
        B[B_S_BAD, k] = s_bad
        # LengthRateConsistency: |ΔL - ½ (v_k + v_{k-1}) T| <= tol
        c_bad = False
        if s[S_C_PRIMED] != 0:
            r = abs((x_v + F[F_C_V, k]) * c[C_C_HALF_T] + x_l - F[F_C_L, k])
            F[F_C_RES, k] = r
            c_bad = not (r <= c[C_C_TOL]) and valid and B[B_C_WAS, k]
        B[B_C_BAD, k] = c_bad
        F[F_C_L, k] = x_l
        F[F_C_V, k] = x_v
        B[B_C_WAS, k] = valid
        # Debounce of the disagreement
        N[I_D_COUNT, k] = N[I_D_COUNT, k] + 1 if c_bad else 0
        d_out = N[I_D_COUNT, k] >= s[S_D_CYCLES]
        B[B_D_OUT, k] = d_out
        # StuckSignal on the load cell, always armed (a live cell always moves: its noise)
        if s[S_Z_PRIMED] != 0:
            hit = abs(x_f - F[F_Z_PREV, k]) < c[C_Z_HALF_Q]
            if valid:
                N[I_Z_RUN, k] = N[I_Z_RUN, k] + 1 if hit else 0
            if N[I_Z_RUN, k] > N[I_Z_MAX, k]:
                N[I_Z_MAX, k] = N[I_Z_RUN, k]
        if valid:
            F[F_Z_PREV, k] = x_f
        z_bad = N[I_Z_RUN, k] >= s[S_Z_CYCLES]
        B[B_Z_BAD, k] = z_bad
        suspect = s_bad or c_bad or z_bad
        if s_bad:
            fired |= FIRED_STUCK
        if d_out:
            fired |= FIRED_DISAGREE
        if z_bad:
            fired |= FIRED_FROZEN
        # ForceTracking, only while the drives are commanded FORCE
        if forcing:
            judged = valid and B[B_CMD, k]
            B[B_JUDGED, k] = judged
            hist[t_new, k] = F[F_U, k]
            pred = F[F_T_PRED, k] + (hist[t_old, k] - F[F_T_PRED, k]) * c[C_T_ALPHA]
            F[F_T_PRED, k] = pred
            res = abs(x_f - pred)
            F[F_T_RES, k] = res
            hit = res > abs(pred) * c[C_T_TOL_REL] + c[C_T_TOL_N] and judged and not settling
            N[I_T_RUN, k] = N[I_T_RUN, k] + 1 if hit else 0
            if N[I_T_RUN, k] > N[I_T_MAX, k]:
                N[I_T_MAX, k] = N[I_T_RUN, k]
            t_bad = N[I_T_RUN, k] >= s[S_T_CYCLES]
            B[B_T_BAD, k] = t_bad
            if t_bad:
                suspect = True
                fired |= FIRED_FORCE
        B[B_SUSPECT, k] = suspect
    for leg in range(leg_suspect.shape[0]):
        any_bad = False
        for j in range(6):
            any_bad = any_bad or B[B_SUSPECT, 6 * leg + j]
        leg_suspect[leg] = any_bad
    s[S_S_PRIMED] = 1
    s[S_C_PRIMED] = 1
    s[S_Z_PRIMED] = 1
    return fired
