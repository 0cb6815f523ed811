"""firmware/kernels/kinematics.py against firmware/kinematics.py (the numpy reference).

Tolerances: Jacobian and lengths 1e-13 (same arithmetic, other order); FK poses 1e-12 m|rad
(both stop at the same 1e-10 m residual after the same iterations), cond 1e-9 relative.
"""

import math

import numpy as np
import pytest

from firmware.geometry import LegGeometry
from firmware.kernels import kinematics as kk
from firmware.kinematics import FkStatus, forward_kinematics, inverse_kinematics, jacobian
from firmware.params import load_params

STATUS = {kk.FK_CONVERGED: FkStatus.CONVERGED, kk.FK_NOT_CONVERGED: FkStatus.NOT_CONVERGED,
          kk.FK_SINGULAR: FkStatus.SINGULAR}


def _cols(geom):
    return np.array(geom.base_cols), np.array(geom.plate_cols)


def _fk(geom, lengths, guess, max_iter=30):
    base, plate = _cols(geom)
    q = np.array(guess, dtype=float)
    st, it, res, cond = kk.forward_kinematics_into(
        base, plate, np.asarray(lengths, float), q, 1e-10, max_iter, 1e8, np.zeros((8, 6, 6)),
        np.zeros(6, dtype=np.int64))
    return STATUS[st], q, it, res, cond


def test_jacobian_matches_the_reference_on_random_poses():
    g = load_params().geometry
    base, plate = _cols(g)
    rng = np.random.default_rng(1)
    J, R, L, s, rb = np.zeros((6, 6)), np.zeros((3, 3)), np.zeros(6), np.zeros((3, 6)), \
        np.zeros((3, 6))
    for _ in range(300):
        q = g.neutral_pose() + rng.normal(0, [0.05, 0.05, 0.05, 0.3, 0.3, 1.0])
        kk.jacobian_into(base, plate, q, J, R, L, s, rb)
        assert np.abs(J - jacobian(g, q)).max() < 1e-13
        assert np.abs(L - inverse_kinematics(g, q)[0]).max() < 1e-13


def test_fk_matches_the_reference_on_random_warm_starts():
    g = load_params().geometry
    rng = np.random.default_rng(2)
    for _ in range(300):
        q = g.neutral_pose() + rng.normal(0, [0.05, 0.05, 0.05, 0.2, 0.2, 0.5])
        lengths = inverse_kinematics(g, q)[0]
        guess = q + rng.normal(0, 0.01, 6)
        ref = forward_kinematics(g, lengths, guess)
        st, pose, it, _res, cond = _fk(g, lengths, guess)
        assert (st, it) == (ref.status, ref.iterations)
        assert np.abs(pose - ref.pose).max() < 1e-12
        assert cond == pytest.approx(ref.cond, rel=1e-9)


@pytest.mark.parametrize("case", ["unreachable", "one_step", "wrapped_yaw"])
def test_fk_edge_cases_agree_with_the_reference(case):
    g = load_params().geometry
    guess = g.neutral_pose()
    lengths = inverse_kinematics(g, guess)[0]
    max_iter = 30
    if case == "unreachable":  # struts that cannot close the loop: Newton wanders, no pose
        lengths = lengths * np.array([3.0, 0.1, 3.0, 0.1, 3.0, 0.1])
    elif case == "one_step":  # a cap of one step from a far guess: not converged
        guess = guess + 0.05
        max_iter = 1
    else:  # the answer's yaw is beyond pi: both wrap it to (-pi, pi]
        q = guess.copy()
        q[5] = math.pi - 1e-3
        lengths = inverse_kinematics(g, q)[0]
        guess = q.copy()
        guess[5] = math.pi + 2e-3
    ref = forward_kinematics(g, lengths, guess, max_iter=max_iter)
    st, pose, _it, _res, _ = _fk(g, lengths, guess, max_iter)
    assert st is ref.status
    if case != "wrapped_yaw":
        assert st is not FkStatus.CONVERGED
    else:
        assert st is FkStatus.CONVERGED and np.abs(pose - ref.pose).max() < 1e-12


def test_fk_on_a_singular_leg_reports_singular_like_the_reference():
    # every plate joint at B's origin: the struts exert no moment, dL/dq is exactly singular
    g = load_params().geometry
    bad = LegGeometry(base_joints=g.base_joints, plate_joints=np.zeros((6, 3)),
                      neutral_height_m=g.neutral_height_m)
    q = bad.neutral_pose()
    lengths = inverse_kinematics(bad, q)[0] + 1e-3
    ref = forward_kinematics(bad, lengths, q)
    st, _, _, _, cond = _fk(bad, lengths, q)
    assert st is ref.status is FkStatus.SINGULAR
    assert cond == math.inf or cond > 1e8
