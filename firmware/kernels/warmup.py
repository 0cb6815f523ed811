"""Load (or, on a fresh installation, compile) every kernel the firmware calls, at boot.

numba compiles a kernel at its first call for the argument types it sees, and loads it from
the cache on later runs: either way the first call is slow (compile: seconds; cache load:
milliseconds). `warm_up` makes those first calls with arrays of the very types the firmware
uses (float64 C-contiguous and writable; piqp's F-ordered matrices; int64 pivots), so the
first control cycle runs at its normal speed and no task overruns its budget at start-up.
Kernels only called from inside other kernels need no warm-up of their own.

The first call also loads numba's lowering registries: the warm-up dispatches without SciPy's
BLAS (`hal.jit.registries_without_scipy`, why there).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from firmware.kernels import condense as kc
from firmware.kernels import control as kctl
from firmware.kernels import estimator as ke
from firmware.kernels import linalg as kl
from firmware.kernels import model as km
from firmware.kernels import supervision as ks
from hal.jit import registries_without_scipy


def warm_up() -> None:
    """Call every kernel the firmware dispatches once, on small valid inputs (once a process)."""
    for part in PARTS:
        part()


def _once(part: Callable[[], None]) -> Callable[[], None]:
    """A part of the warm-up that runs once a process, dispatching without SciPy's BLAS."""
    done = False

    @functools.wraps(part)
    def run() -> None:
        nonlocal done
        if not done:
            with registries_without_scipy():
                part()
            done = True

    return run


def _leg() -> tuple[np.ndarray, ...]:
    """Fresh small inputs: zeros (6,), eye(6), eye(3), base and plate points (3, 6), a pose."""
    base = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 5, 6)]).T.copy()
    q = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    return np.zeros(6), np.eye(6), np.eye(3), base, 0.7 * base, q


@_once
def warm_up_estimator() -> None:
    """The estimator's kernels (and the forward kinematics, the LU solve they call)."""
    z6, e6, I3, base, plate, q = _leg()
    piv = np.zeros(6, dtype=np.int64)
    ke.estimate_into(base, plate, I3.copy(), np.array([1e-10, 30.0, 1e8, 1.0, 1e-3, 0.5]),
                     np.ones(6), z6.copy(), z6.copy(), q.copy(), np.zeros(6), np.zeros(6),
                     np.zeros(6), z6.copy(), np.zeros(2, dtype=np.int64), np.zeros(ke.EST_WS),
                     piv)
    kl.solve_into(e6, z6, np.zeros(6), np.zeros((6, 6)), piv)
    n = 1  # the legs' bank (firmware/estimator.py `EstimatorBank`): one leg's rows
    readings = np.zeros((n, 3, 6))
    readings[:, 0] = 1.0
    ke.estimate_legs_into(base[None].copy(), plate[None].copy(), I3[None].copy(),
                          np.array([[1e-10, 30.0, 1e8, 1.0, 1e-3, 0.5]]), readings,
                          np.ones(n, dtype=bool), q[None].copy(), np.zeros((n, 6)),
                          np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6)),
                          np.zeros((n, 2), dtype=np.int64), np.zeros((n, ke.EST_WS)),
                          np.zeros((n, 6), dtype=np.int64), np.zeros((n, 2), dtype=np.int64))


@_once
def warm_up_model() -> None:
    """The leg model's kernels (linearisation, discretisation) and the twist preview."""
    z6, _, I3, base, plate, q = _leg()
    J = np.zeros((6, 6))
    consts = np.array([1.0, 0.0, 0.0, -9.81, 1.0, 0.0, 1e-3, 1e-3, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    for nx in (12, 18):
        Ad, Bd, cd = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx)
        km.leg_model_into(base, plate, I3.copy(), I3.copy(), consts, q, z6.copy(), z6.copy(),
                          z6.copy(), z6.copy(), J, Ad, Bd, cd, np.zeros(nx), np.zeros(km.LEG_WS))
    km.twist_preview_into(np.zeros((7, 6)), 1e-3, 0.0, z6, np.zeros((5, 12)))


@_once
def warm_up_qp() -> None:
    """The MPC's condensing and QP kernels and the sensor checks."""
    z6 = np.zeros(6)
    for nx in (12, 18):
        Ad, Bd, cd = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx)
        for nr, nzu in ((0, 6), (6, 12)):  # Nc = 1 (no input rows) and Nc > 1
            mv = np.ones((10, 12))
            P, G = np.zeros((nzu + 1, nzu + 1), order="F"), np.zeros((nr + 24, nzu + 1), order="F")
            lP = np.zeros((nzu, nzu), order="F")
            kc.condense_into(Ad, Bd, cd, np.zeros(nx), z6, np.zeros(12), 6,
                             np.array([1.0, -1.0, 1.0, 1.0]), mv,
                             np.zeros(3 * nx * 7 + 2 * 12 * nzu + 24), lP, np.zeros(nzu),
                             np.zeros(nzu), np.zeros(nzu), np.zeros(nr), np.zeros(nr), P,
                             np.zeros(nzu + 1), G, np.zeros(nzu + 1), np.zeros(nzu + 1),
                             np.zeros(nr + 24), np.zeros(nr + 24))
    kc.finish_into(np.zeros(7), np.zeros((7, 7), order="F"), np.zeros(7), 1.0, z6, -np.ones(6),
                   np.ones(6), np.zeros((1, 6)))
    ks.sensor_checks_into(np.zeros((ks.F_ROWS, 6)), np.zeros((ks.I_ROWS, 6), dtype=np.int64),
                          np.zeros((ks.B_ROWS, 6), dtype=bool), np.zeros((2, 6)),
                          np.zeros(ks.C_LEN), np.zeros(ks.S_LEN, dtype=np.int64),
                          np.zeros(1, dtype=bool))


@_once
def warm_up_control() -> None:
    """The compiled leg path (firmware/kernels/control.py): one leg, Np = 2, Nc = 1, nx = 12."""
    z6 = np.zeros(6)
    base = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 5, 6)]).T.copy()
    I3 = np.eye(3)
    consts = np.array([1.0, 0.0, 0.0, -9.81, 1.0, 0.0, 1e-3, 1e-3, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    nx, n_p, nzu, nyr = 12, 2, 6, 12
    J = np.zeros((6, 6))
    lP = np.zeros((nzu, nzu), order="F")
    fP, fG = np.zeros((nzu + 1, nzu + 1), order="F"), np.zeros((2 * nyr, nzu + 1), order="F")
    kctl.mpc_pre_into(
        np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), 0.0, False, z6.copy(), z6.copy(), z6.copy(),
        z6.copy(), np.zeros((n_p, 6)), 1e-3, np.zeros(6), np.zeros((n_p, 6)), base, 0.7 * base,
        I3.copy(), I3.copy(), consts, np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), z6.copy(),
        z6.copy(), z6.copy(), z6.copy(), J, np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx),
        np.zeros(nx), np.zeros(km.LEG_WS), 6, np.array([1.0, -1.0, 1.0, 1.0]),
        np.ones((10, nyr)), np.zeros((n_p + 1) * nx * 7 + 2 * nyr * nzu + 2 * nyr), lP,
        np.zeros(nzu), np.zeros(nzu), np.zeros(nzu), np.zeros(0), np.zeros(0), fP,
        np.zeros(nzu + 1), fG, np.zeros(nzu + 1), np.zeros(nzu + 1), np.zeros(2 * nyr),
        np.zeros(2 * nyr), np.zeros(kctl.PRE_OUT))
    kctl.wrench_edits_into(z6.copy(), np.eye(6), True, True, np.ones(2), np.zeros(2),
                           np.zeros(kctl.EDIT_CONSTS), -1.0, 1.0, z6.copy(), z6.copy(),
                           np.zeros((6, 6)), np.zeros(6, dtype=np.int64))

PARTS = (warm_up_model, warm_up_estimator, warm_up_qp, warm_up_control)
"""The warm-up in parts a cold installation compiles in separate processes (`hal.jit.
load_or_compile`); a new kernel call goes into the part whose kernels it shares callees with
(a callee shared by two parts compiles in both)."""
