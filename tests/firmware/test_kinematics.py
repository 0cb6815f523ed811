"""firmware/kinematics.py: IK, the Jacobian J_p of Eq. (10), Newton-Raphson FK and its failures."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.errors import KinematicsError
from firmware.geometry import leg_geometry
from firmware.kinematics import (
    FkStatus,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    length_jacobian,
    strut_rates,
    twist_from_strut_rates,
)
from firmware.params import load_params
from firmware.rotation import euler_rate_matrix, euler_rate_matrix_inv

GEOM = load_params().geometry
NEUTRAL = GEOM.neutral_pose()
HALF = np.array([0.16, 0.16, 0.12, 0.15, 0.15, 0.10])  # the test workspace (docs/geometry.md)

def _lengths(q):
    return inverse_kinematics(GEOM, q)[0]


offsets = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(lambda u: np.array(u) * HALF)


def test_neutral_lengths_match_hand_derivation():
    # every strut spans 40 deg between its base and plate joint angles (conventions.md layout)
    ra, rb, h = 0.244, 0.170, 0.976
    expected = math.sqrt(h**2 + ra**2 + rb**2 - 2 * ra * rb * math.cos(math.radians(40)))
    L, s = inverse_kinematics(GEOM, NEUTRAL)
    np.testing.assert_allclose(L, expected, rtol=1e-14)
    np.testing.assert_allclose(s[:, 2], -h / expected, rtol=1e-14)  # from base down to plate
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0)


def test_ik_strut_vectors_close_the_vector_loop():
    q = NEUTRAL + np.array([0.05, -0.02, 0.03, 0.1, -0.05, 0.07])
    from firmware.rotation import rotation_matrix

    L, s = inverse_kinematics(GEOM, q)
    R = rotation_matrix(*q[3:])
    lhs = GEOM.base_joints + L[:, None] * s  # a_i + L_i s_i must be the plate joint in A
    np.testing.assert_allclose(lhs, q[:3] + GEOM.plate_joints @ R.T, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(offsets)
def test_fk_of_ik_returns_pose_from_neutral_start(dq):
    q = NEUTRAL + dq
    L, _ = inverse_kinematics(GEOM, q)
    res = forward_kinematics(GEOM, L, NEUTRAL)
    assert res.status is FkStatus.CONVERGED
    assert res.residual_m <= 1e-10
    # pose error <= |J^-1| * residual: near the workspace's edge |J^-1| reaches ~20 rad/m
    # (a yaw error of 1.24e-9 rad was drawn once), so 1e-8 and not the residual's own 1e-10
    np.testing.assert_allclose(res.pose, q, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(offsets, st.lists(st.floats(-1e-3, 1e-3), min_size=6, max_size=6))
def test_fk_warm_start_from_nearby_pose_is_fast(dq, nudge):
    q = NEUTRAL + dq
    L, _ = inverse_kinematics(GEOM, q)
    res = forward_kinematics(GEOM, L, q + np.array(nudge))
    assert res.status is FkStatus.CONVERGED
    np.testing.assert_allclose(res.pose, q, atol=1e-9)
    assert res.iterations <= 3  # quadratic convergence from ~1 mm / 1 mrad


def test_fk_guess_already_exact_takes_no_step():
    L, _ = inverse_kinematics(GEOM, NEUTRAL)
    res = forward_kinematics(GEOM, L, NEUTRAL)
    assert res.status is FkStatus.CONVERGED and res.iterations == 0
    assert 1 < res.cond < 1e3
    assert forward_kinematics(GEOM, L, NEUTRAL, max_iter=0).status is FkStatus.CONVERGED
    near = forward_kinematics(GEOM, L, NEUTRAL + 1e-4, max_iter=0)
    assert near.status is FkStatus.NOT_CONVERGED and near.pose is None


def test_fk_wraps_yaw_into_pi_range():
    q = NEUTRAL + np.array([0, 0, 0, 0, 0, 0.05])
    L, _ = inverse_kinematics(GEOM, q)
    res = forward_kinematics(GEOM, L, q + np.array([0, 0, 0, 0, 0, 2 * math.pi]))
    assert res.pose[5] == pytest.approx(0.05, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(offsets)
def test_length_jacobian_matches_finite_differences_of_ik(dq):
    q = NEUTRAL + dq
    h = 1e-6
    fd = np.empty((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        fd[:, k] = (_lengths(q + e) - _lengths(q - e)) / (2 * h)
    # dL/dq = J_p^T blockdiag(I, T(euler)) (brief: the Euler-rate map enters through T)
    U = np.eye(6)
    U[3:, 3:] = euler_rate_matrix(*q[3:])
    np.testing.assert_allclose(jacobian(GEOM, q).T @ U, fd, atol=1e-8)
    np.testing.assert_allclose(length_jacobian(GEOM, q), fd, atol=1e-8)


def test_strut_rates_match_motion_along_a_twist():
    q = NEUTRAL + np.array([0.04, 0.03, -0.05, 0.08, -0.1, 0.05])
    nu = np.array([0.3, -0.2, 0.1, 0.6, -0.4, 0.5])
    qdot = np.concatenate([nu[:3], euler_rate_matrix_inv(*q[3:]) @ nu[3:]])
    h = 1e-6
    Ldot = (_lengths(q + h * qdot) - _lengths(q - h * qdot)) / (2 * h)
    J = jacobian(GEOM, q)
    np.testing.assert_allclose(strut_rates(J, nu), Ldot, atol=1e-8)
    np.testing.assert_allclose(twist_from_strut_rates(J, Ldot), nu, atol=1e-6)


def test_jacobian_columns_are_unit_vector_and_moment():
    q = NEUTRAL + np.array([0.0, 0.0, 0.0, 0.0, 0.1, 0.0])
    J = jacobian(GEOM, q)
    _, s = inverse_kinematics(GEOM, q)
    np.testing.assert_allclose(J[:3].T, s)
    # the moment of each unit strut force about B's origin must be perpendicular to it
    np.testing.assert_allclose(np.einsum("ij,ij->i", J[3:].T, s), 0.0, atol=1e-15)


def test_fk_reports_not_converged_without_a_pose():
    q = NEUTRAL + np.array([0.15, -0.15, 0.1, 0.15, -0.15, 0.1])
    L, _ = inverse_kinematics(GEOM, q)
    res = forward_kinematics(GEOM, L, NEUTRAL, max_iter=1)
    assert res.status is FkStatus.NOT_CONVERGED
    assert res.pose is None
    assert res.residual_m > 1e-10 and res.iterations == 1


def test_fk_of_unreachable_lengths_gives_no_pose():
    res = forward_kinematics(GEOM, np.array([0.2, 3.0, 0.2, 3.0, 0.2, 3.0]), NEUTRAL)
    assert res.status is not FkStatus.CONVERGED
    assert res.pose is None


def test_fk_reports_singular_at_gimbal_lock():
    q = NEUTRAL + np.array([0, 0, 0, 0, math.pi / 2 - 1e-10, 0])
    L, _ = inverse_kinematics(GEOM, q)
    res = forward_kinematics(GEOM, L, q)
    assert res.status is FkStatus.SINGULAR
    assert res.pose is None and res.cond > 1e8


def test_fk_reports_singular_for_a_degenerate_leg():
    # plate joints straight below base joints: all struts vertical, no lateral stiffness at all
    angles = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    geom = leg_geometry(0.4, 0.4, 1.0, angles, angles)
    L, _ = inverse_kinematics(geom, geom.neutral_pose())
    res = forward_kinematics(geom, L, geom.neutral_pose() + np.array([0.01, 0, 0, 0, 0, 0]))
    assert res.status is FkStatus.SINGULAR and res.pose is None


@pytest.mark.parametrize("bad", [[1.0, 1.0, 1.0, 1.0, 1.0, -1.0], [1.0] * 5 + [math.nan]])
def test_fk_refuses_impossible_lengths(bad):
    with pytest.raises(KinematicsError, match="finite and positive"):
        forward_kinematics(GEOM, np.array(bad), NEUTRAL)


def test_twist_from_singular_jacobian_raises():
    with pytest.raises(KinematicsError, match="singular"):
        twist_from_strut_rates(np.zeros((6, 6)), np.ones(6))
