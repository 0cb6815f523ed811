"""firmware/kernels/control.py: the leg's compiled MPC path against the same steps one by one.

The one-by-one path (`LegController` with the fused path switched off: `GsModule.step`, the
preview, `_Linearisation.update`, `Mpc.solve`, the wrench edits and `_at_limit` in numpy around
the single kernels) is what the fused kernels replace; they do the same arithmetic in the same
order, so the tolerance is none: commands, references, integrator states and the QP data are
compared bit for bit, over random estimates with every outer loop, the X/Y scale, the yaw push,
pose-only and pose-and-twist outputs, Nc = 1 and 2 and the G/s integral frozen or not. The
numpy helpers' clip semantics (signed zeros, NaN) and the edits' edge cases are checked alone.
"""

import numpy as np
import pytest

from firmware.errors import KinematicsError
from firmware.estimator import LegEstimate
from firmware.kernels import control as kc
from firmware.leg_controller import LegController, LegInputs
from firmware.params import load_params
from firmware.references import NEUTRAL_POSE, Hold, Sine


def _pair(outer: str, xy_gain: float, overrides: tuple[str, ...], ref):
    p = load_params(overrides=list(overrides))
    out = []
    for fused in (True, False):
        c = LegController(p.geometry, p.plate, p.controllers, kind="mpc", outer=outer,
                          reference=ref, period_s=0.003, delay_s=0.0015, xy_gain=xy_gain,
                          free_base=True)
        c._fused = fused  # False: the single kernels and numpy around them, as before fusing
        est = LegEstimate(pose=np.array(NEUTRAL_POSE, dtype=float),
                          strut_forces=np.full(6, -100.0), support_force=600.0, valid=True)
        c.activate(est, f_target=600.0)
        out.append((c, est))
    return out


NO_TWIST = "mpc.qv_diag=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"
CASES = [
    ("adaptive", 1.0, (), "sine"),
    ("adaptive", 0.5, (), "sine"),
    ("adaptive", 1.0, (), "hold"),  # a constant reference: sampled once at construction
    ("constant", 1.0, ("mpc.nc=1",), "sine"),
    ("off", 1.0, (NO_TWIST,), "sine"),
    ("off", 1.0, (NO_TWIST,), "hold"),
    ("adaptive", 0.7, (NO_TWIST, "gs.mode=\"per_second\""), "sine"),
]


@pytest.mark.parametrize(("outer", "xy_gain", "overrides", "ref"), CASES)
def test_the_fused_path_is_the_single_kernels_bit_for_bit(outer, xy_gain, overrides, ref):
    rng = np.random.default_rng(11)
    pose0 = np.add(NEUTRAL_POSE, (0.002, -0.001, 0.003, 0.01, -0.02, 0.005))
    reference = Sine("pitch", 0.05, 2.0) if ref == "sine" else Hold(pose0)
    (a, est_a), (b, est_b) = _pair(outer, xy_gain, overrides, reference)
    for k in range(40):
        pose = np.array(NEUTRAL_POSE) + rng.normal(0, [2e-3] * 3 + [5e-3] * 3)
        twist = rng.normal(0, [0.02] * 3 + [0.1] * 3)
        wrench = rng.normal(0, [20.0, 20.0, 100.0, 5.0, 5.0, 5.0])
        forces = rng.normal(-100.0, 30.0, 6)
        support = float(rng.normal(600.0, 40.0))
        for e in (est_a, est_b):
            e.pose, e.twist, e.wrench_ext = pose.copy(), twist.copy(), wrench.copy()
            e.strut_forces, e.support_force = forces.copy(), support
        push = k % 3 != 0  # some cycles without the yaw push (its edit is skipped)
        inputs = LegInputs(f_correction=float(k), f_xy=np.array([k * 1.5, -k * 2.0]) * push,
                           others_saturated=k % 7 == 3)  # some cycles hold the integrals
        ua = a.step(est_a, (k + 1) * 3_000_000, inputs=inputs)
        ub = b.step(est_b, (k + 1) * 3_000_000, inputs=inputs)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_array_equal(a.last_ref, b.last_ref)
        np.testing.assert_array_equal(a.gs.correction, b.gs.correction)
        np.testing.assert_array_equal(a.mpc.plan(), b.mpc.plan())
        assert a.saturated == b.saturated
        assert a.z_offset == b.z_offset
        ra, rb = a.last_result, b.last_result
        assert (ra.status, ra.cost, ra.slack, ra.fallback) == (rb.status, rb.cost, rb.slack,
                                                              rb.fallback)
    assert a.mpc.counters == b.mpc.counters


def test_the_fused_path_fills_the_qp_the_single_kernels_fill():
    # the QP data themselves (lean and full), after a cycle whose limits are reachable
    over = ("mpc.y_min=[-0.2, -0.2, -1.2, -0.01, -0.01, -0.35]",
            "mpc.y_max=[0.2, 0.2, -0.75, 0.01, 0.01, 0.35]")
    (a, est_a), (b, est_b) = _pair("adaptive", 1.0, over, Sine("pitch", 0.05, 2.0))
    for k in range(5):
        a.step(est_a, (k + 1) * 3_000_000)
        b.step(est_b, (k + 1) * 3_000_000)
    assert a.mpc.counters["full_qp"] == b.mpc.counters["full_qp"] > 0
    for qa, qb in ((a.mpc._lean, b.mpc._lean), (a.mpc._full, b.mpc._full)):
        for name in ("P", "c", "G", "h_l", "h_u", "x_l", "x_u"):
            va, vb = getattr(qa, name), getattr(qb, name)
            if va is not None:
                np.testing.assert_array_equal(va, vb)


def test_the_fused_path_raises_at_gimbal_lock_like_the_single_kernels():
    for ctrl, est in _pair("adaptive", 1.0, (), Hold()):
        est.pose = np.array(NEUTRAL_POSE, dtype=float)
        est.pose[4] = np.pi / 2
        with pytest.raises(KinematicsError, match="gimbal lock"):
            ctrl.step(est, 3_000_000)


@pytest.mark.parametrize("a", [0.0, -0.0, 1.0, -1.0, np.nan, np.inf])
@pytest.mark.parametrize("b", [0.0, -0.0, 1.0, -1.0, np.nan, -np.inf])
def test_the_clips_are_numpys_maximum_and_minimum_to_the_sign_of_zero(a, b):
    for fn, ref in ((kc._np_max, np.maximum), (kc._np_min, np.minimum)):
        got, want = fn(a, b), float(ref(np.array([a]), np.array([b]))[0])
        assert (got == want or (got != got and want != want))
        assert np.signbit(got) == np.signbit(want) or want != want


def _edits(u, J, f_xy=(0.0, 0.0), fz=None, force_z=False, scale=False, gain=(1.0, 1.0)):
    fz = np.zeros(kc.EDIT_CONSTS) if fz is None else fz
    out = np.array(u, dtype=float)
    sat = kc.wrench_edits_into(out, np.asarray(J, float), force_z, scale, np.array(gain),
                               np.array(f_xy, float), fz, -700.0, 700.0, np.zeros(6),
                               np.zeros(6), np.zeros((6, 6)), np.zeros(6, dtype=np.int64))
    return sat, out


def test_the_edits_report_a_singular_jacobian_and_never_call_a_nan_saturated():
    fz = np.zeros(kc.EDIT_CONSTS)
    fz[9], fz[10] = -686.0, 686.0
    assert _edits(np.zeros(6), np.zeros((6, 6)), f_xy=(1.0, 0.0), fz=fz)[0] == -1
    assert _edits([0.0, 690.0, 0, 0, 0, 0], np.eye(6), fz=fz)[0] == 1  # at or beyond: saturated
    assert _edits([0.0, 686.0, 0, 0, 0, 0], np.eye(6), fz=fz)[0] == 1
    assert _edits([0.0, -686.0, 0, 0, 0, 0], np.eye(6), fz=fz)[0] == 1
    assert _edits([0.0, 685.9, 0, 0, 0, 0], np.eye(6), fz=fz)[0] == 0
    assert _edits([np.nan, 690.0, 0, 0, 0, 0], np.eye(6), fz=fz)[0] == 0  # numpy's max is nan
    # no edit asked: u untouched; a push beyond the box is clipped into it
    assert _edits([1.0] * 6, np.eye(6), fz=fz)[1].tolist() == [1.0] * 6
    sat, u = _edits([650.0] * 6, np.eye(6), f_xy=(100.0, -2000.0), fz=fz)
    assert u.tolist() == [700.0, -700.0, 650.0, 650.0, 650.0, 650.0] and sat == 1
