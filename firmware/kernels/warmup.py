"""Load (or, on a fresh installation, compile) every kernel once, at boot, not in a task.

numba compiles a kernel at its first call for the argument types it sees, and loads it from
the cache on later runs: either way the first call is slow (compile: seconds; cache load:
milliseconds). `warm_up` makes those first calls with arrays of the very types the firmware
uses (float64 C-contiguous and writable; piqp's F-ordered matrices; int64 pivots), so the
first control cycle runs at its normal speed and no task overruns its budget at start-up.
"""

from __future__ import annotations

import numpy as np

from firmware.kernels import condense as kc
from firmware.kernels import estimator as ke
from firmware.kernels import kinematics as kk
from firmware.kernels import linalg as kl
from firmware.kernels import model as km

_done = False


def warm_up() -> None:
    """Call every kernel once on small valid inputs (idempotent within a process)."""
    global _done
    if _done:
        return
    z6, e6 = np.zeros(6), np.eye(6)
    base = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 5, 6)]).T.copy()
    plate = 0.7 * base
    q = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    L = np.zeros(6)
    work = np.zeros((8, 6, 6))
    piv = np.zeros(6, dtype=np.int64)
    R, s, rb, J = np.eye(3), np.zeros((3, 6)), np.zeros((3, 6)), np.zeros((6, 6))
    kk.jacobian_into(base, plate, q, J, R, L, s, rb)
    kk.forward_kinematics_into(base, plate, L.copy(), q.copy(), 1e-10, 30, 1e8, work, piv)
    kl.solve_into(e6, z6, np.zeros(6), np.zeros((6, 6)), piv)
    I3 = np.eye(3)
    Ti, W, K, g = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((6, 6)), np.zeros(6)
    km.linearise_into(base, plate, 1.0, I3.copy(), I3.copy(), q, z6.copy(), z6.copy(),
                      np.zeros(3), J, Ti, W, K, g, work)
    consts = np.array([1.0, 0.0, 0.0, -9.81, 1.0, 0.0, 1e-3, 1e-3])
    for nx in (12, 18):
        Ad, Bd, cd = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx)
        km.leg_model_into(base, plate, I3.copy(), I3.copy(), consts, q, z6.copy(), z6.copy(),
                          z6.copy(), z6.copy(), J, Ad, Bd, cd, np.zeros(nx), np.zeros(km.LEG_WS))
        km.discretise_into(Ti, W, K, g, 1.0, 0.0, 1e-3, Ad, Bd, cd, np.zeros((12, 3, 6)),
                           np.zeros(km.MAX_TERMS + 3))
        x = np.zeros(nx)
        km.affine_step_into(Ad, Bd, cd, x, z6, np.zeros(nx))
        Z = np.zeros((3, nx, 7))
        theta, yfree = np.zeros((12, 6)), np.zeros(12)
        kc.predict_into(Ad, Bd, cd, x, z6, 6, Z, theta, yfree)
    km.twist_preview_into(np.zeros((7, 6)), 1e-3, 0.0, z6, np.zeros((5, 12)))
    ew = np.zeros(12)
    kc.cost_terms(theta, yfree, np.zeros(12), np.ones(12), 1.0, np.zeros(12), np.ones(12), ew)
    P, G = np.zeros((7, 7), order="F"), np.zeros((24, 7), order="F")
    c, xl, xu = np.zeros(7), np.zeros(7), np.zeros(7)
    hl, hu = np.zeros(24), np.zeros(24)
    kc.fill_qp(theta, ew, np.ones(12), 1.0, np.ones(6), z6, -np.ones(6), np.ones(6), -1.0, 1.0,
               np.zeros(0), np.zeros(0), P, c, xl, xu, hl, hu, np.zeros((12, 6)))
    kc.fill_output_rows(theta, yfree, -np.ones(12), np.ones(12), 1.0, 1.0, 0, P, G, hl, hu)
    kc.finish_into(np.zeros(7), P, c, 1.0, z6, -np.ones(6), np.ones(6), np.zeros((1, 6)))
    ke.wrench_update(J, R, 1.0, I3.copy(), z6.copy(), z6.copy(), True, z6, np.zeros(6),
                     np.zeros(6), z6, 1e-3, 0.5, True, np.zeros(6), np.zeros((3, 3, 3)))
    _done = True
