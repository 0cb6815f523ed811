"""Load (or, on a fresh installation, compile) every kernel the firmware calls, at boot.

numba compiles a kernel at its first call for the argument types it sees, and loads it from
the cache on later runs: either way the first call is slow (compile: seconds; cache load:
milliseconds). `warm_up` makes those first calls with arrays of the very types the firmware
uses (float64 C-contiguous and writable; piqp's F-ordered matrices; int64 pivots), so the
first control cycle runs at its normal speed and no task overruns its budget at start-up.
Kernels only called from inside other kernels need no warm-up of their own.
"""

from __future__ import annotations

import numpy as np

from firmware.kernels import condense as kc
from firmware.kernels import estimator as ke
from firmware.kernels import linalg as kl
from firmware.kernels import model as km

_done = False


def warm_up() -> None:
    """Call every kernel the firmware dispatches once, on small valid inputs (once a process)."""
    global _done
    if _done:
        return
    z6, e6, I3 = np.zeros(6), np.eye(6), np.eye(3)
    base = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 5, 6)]).T.copy()
    plate = 0.7 * base
    q = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    piv = np.zeros(6, dtype=np.int64)
    J = np.zeros((6, 6))
    ke.estimate_into(base, plate, I3.copy(), np.array([1e-10, 30.0, 1e8, 1.0, 1e-3, 0.5]),
                     np.ones(6), z6.copy(), z6.copy(), q.copy(), np.zeros(6), np.zeros(6),
                     np.zeros(6), z6.copy(), np.zeros(2, dtype=np.int64), np.zeros(ke.EST_WS),
                     piv)
    kl.solve_into(e6, z6, np.zeros(6), np.zeros((6, 6)), piv)
    consts = np.array([1.0, 0.0, 0.0, -9.81, 1.0, 0.0, 1e-3, 1e-3])
    for nx in (12, 18):
        Ad, Bd, cd = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx)
        km.leg_model_into(base, plate, I3.copy(), I3.copy(), consts, q, z6.copy(), z6.copy(),
                          z6.copy(), z6.copy(), J, Ad, Bd, cd, np.zeros(nx), np.zeros(km.LEG_WS))
        x = np.zeros(nx)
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
    _done = True
