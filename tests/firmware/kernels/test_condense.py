"""firmware/kernels/condense.py (via `Mpc(compiled=True)`) against the numpy reference
`Mpc(compiled=False)`: the QP handed to piqp, and the solve's command.

Tolerance: every QP array 1e-10 relative to its largest entry (the same sums in another order);
commands 1e-6 N (piqp's own tolerance dominates), on a closed loop of the Stewart model with
several horizons, twist outputs, tight workspace limits (the full QP) and bad inputs.
"""

import numpy as np
import pytest

from firmware.model import continuous_model, discretize
from firmware.mpc import Mpc, MpcParams
from firmware.params import load_params

FIELDS = ("P", "c", "G", "h_l", "h_u", "x_l", "x_u", "y_free", "theta")


def _loop(p: MpcParams, n: int, seed: int):
    fp = load_params()
    g, plate = fp.geometry, fp.plate
    rng = np.random.default_rng(seed)
    mpc = Mpc(p, compiled=False)
    q, nu = g.neutral_pose(), np.zeros(6)
    u = np.full(6, -100.0)
    for k in range(n):
        md = discretize(continuous_model(g, plate, q, nu), 0.003)
        x = np.concatenate([q, nu])
        ref = np.tile(g.neutral_pose() + 0.01 * np.sin(0.1 * k), (p.np, 1))
        if mpc.ny == 12:
            ref = np.hstack([ref, np.zeros_like(ref)])
        yield md, x, ref, u.copy()
        u = mpc.solve(md, x, ref, u).u
        x = md.Ad @ x + md.Bd @ u + md.cd + rng.normal(0, 1e-5, 12)
        q, nu = x[:6], x[6:]


def _tight():
    q0 = load_params().geometry.neutral_pose()
    return MpcParams(y_min=tuple(q0 - 0.004), y_max=tuple(q0 + 0.004))


CASES = {
    "np5_nc2": MpcParams(),
    "np5_nc1": MpcParams(np=5, nc=1),
    "np10_nc4_twist": MpcParams(np=10, nc=4, qv_diag=(1e2,) * 3 + (1e1,) * 3),
    "tight_limits": None,
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_condensed_qp_and_the_command_match_the_reference(case):
    p = CASES[case] or _tight()
    a, b = Mpc(p, compiled=True), Mpc(p, compiled=False)
    fulls = 0
    for md, x, ref, u in _loop(p, 60, 3):
        qa, qb = a.build_qp(md, x, ref, u), b.build_qp(md, x, ref, u)
        assert qa.uses_full == qb.uses_full
        fulls += qa.uses_full
        for f in FIELDS:
            va, vb = getattr(qa, f), getattr(qb, f)
            fin = np.isfinite(vb)
            assert np.array_equal(np.isfinite(va), fin), f
            if fin.any():
                assert np.abs(va[fin] - vb[fin]).max() <= 1e-10 * np.abs(vb[fin]).max(), f
        assert qa.const == pytest.approx(qb.const, rel=1e-10, abs=1e-12)
        assert qa.cost_scale == pytest.approx(qb.cost_scale, rel=1e-12)
        ra, rb = a.solve(md, x, ref, u), b.solve(md, x, ref, u)
        assert (ra.status, ra.fallback) == (rb.status, rb.fallback)
        assert ra.u == pytest.approx(rb.u, abs=1e-6)
        assert ra.cost == pytest.approx(rb.cost, rel=1e-6, abs=1e-9)
    if case == "tight_limits":
        assert fulls > 0  # the full QP (σ, output rows) was exercised


@pytest.mark.parametrize("bad", ["nan_state", "wrong_shape", "inf_u_prev"])
def test_bad_inputs_fall_back_like_the_reference(bad):
    p = MpcParams()
    md, x, ref, u = next(_loop(p, 1, 4))
    if bad == "nan_state":
        x = x.copy()
        x[3] = np.nan
    elif bad == "wrong_shape":
        ref = ref[:-1]
    else:
        u = u.copy()
        u[0] = np.inf
    ra = Mpc(p, compiled=True).solve(md, x, ref, u)
    rb = Mpc(p, compiled=False).solve(md, x, ref, u)
    assert ra.fallback and rb.fallback
    assert ra.status == rb.status
    assert np.array_equal(ra.u, rb.u)
