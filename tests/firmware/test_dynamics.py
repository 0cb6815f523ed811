"""firmware/dynamics.py: Newton-Euler model of Eqs. (2)-(10)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.dynamics import (
    base_compliance,
    coriolis_matrix,
    forward_dynamics,
    gravity_wrench,
    inverse_dynamics,
    mass_matrix,
    wheel_contact_wrench,
)
from firmware.errors import KinematicsError
from firmware.geometry import leg_geometry
from firmware.kinematics import inverse_kinematics, jacobian
from firmware.params import load_params
from firmware.rotation import rotation_matrix

P = load_params()
GEOM, PLATE = P.geometry, P.plate
NEUTRAL = GEOM.neutral_pose()
G = 9.81

vec6 = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array)
HALF = np.array([0.16, 0.16, 0.12, 0.15, 0.15, 0.10])


def test_zero_strut_forces_fall_at_g():
    q = NEUTRAL + np.array([0.05, 0.02, -0.03, 0.1, -0.1, 0.05])
    acc = forward_dynamics(GEOM, PLATE, q, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(acc, [0, 0, -G, 0, 0, 0], atol=1e-12)


def test_static_balance_at_neutral_is_six_equal_tension_forces():
    # sum_i f_i s_i + m g = 0; by the layout's 3-fold and mirror symmetry all f_i are equal and
    # the x, y forces and all moments cancel, so 6 f s_z = m g  ->  f = -m g_z / (6 s_z)
    ra, rb, h = 0.244, 0.170, 0.976
    L = math.sqrt(h**2 + ra**2 + rb**2 - 2 * ra * rb * math.cos(math.radians(40)))
    s_z = -h / L
    f_expected = -PLATE.mass_kg * (-G) / (6 * s_z)
    assert f_expected == pytest.approx(-10.636, abs=1e-3)  # tension: the plate hangs
    f = inverse_dynamics(GEOM, PLATE, NEUTRAL, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(f, f_expected, rtol=1e-12)
    np.testing.assert_allclose(forward_dynamics(GEOM, PLATE, NEUTRAL, np.zeros(6), f), 0,
                               atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(vec6, vec6, vec6, vec6)
def test_inverse_then_forward_dynamics_returns_accelerations(dq, nu, acc, w):
    q = NEUTRAL + dq * HALF
    nu = nu * np.array([0.5, 0.5, 0.5, 2.0, 2.0, 2.0])
    acc = acc * 20.0
    w_ext = w * np.array([100, 100, 600, 20, 20, 5])
    f = inverse_dynamics(GEOM, PLATE, q, nu, acc, wrench_ext=w_ext)
    back = forward_dynamics(GEOM, PLATE, q, nu, f, wrench_ext=w_ext)
    np.testing.assert_allclose(back, acc, atol=1e-9)


def test_euler_equation_in_frame_b_holds():
    # Eq. (3): I_p w_dot_B + w_B x I_p w_B = sum b_i x f_B,i  (checks the A-frame form, Eq. 9)
    q = NEUTRAL + np.array([0.02, -0.03, 0.04, 0.12, -0.08, 0.09])
    nu = np.array([0.1, 0.2, -0.1, 1.5, -0.7, 2.0])
    f = np.array([30.0, -20.0, 5.0, 12.0, -40.0, 8.0])
    acc = forward_dynamics(GEOM, PLATE, q, nu, f)
    R = rotation_matrix(*q[3:])
    w_B, wd_B = R.T @ nu[3:], R.T @ acc[3:]
    _, s = inverse_kinematics(GEOM, q)
    torque_B = sum(np.cross(GEOM.plate_joints[i], R.T @ (s[i] * f[i])) for i in range(6))
    inertia = PLATE.inertia
    np.testing.assert_allclose(inertia @ wd_B + np.cross(w_B, inertia @ w_B), torque_B,
                               atol=1e-12)
    # Eq. (2): m v_dot = m g + sum f_i s_i
    np.testing.assert_allclose(PLATE.mass_kg * acc[:3],
                               PLATE.mass_kg * np.array([0, 0, -G]) + s.T @ f, atol=1e-12)


def test_mass_and_coriolis_matrices():
    R = rotation_matrix(0.2, -0.1, 0.4)
    M = mass_matrix(PLATE, R)
    np.testing.assert_allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    np.testing.assert_allclose(M[:3, :3], PLATE.mass_kg * np.eye(3))
    np.testing.assert_allclose(M[3:, 3:], R @ np.diag([0.32, 0.32, 0.64]) @ R.T)
    omega = np.array([0.7, -1.2, 0.4])
    C = coriolis_matrix(PLATE, R, omega)
    nu = np.concatenate([[1.0, 2.0, 3.0], omega])
    gyro = C @ nu
    np.testing.assert_allclose(gyro[:3], 0)
    np.testing.assert_allclose(gyro[3:], np.cross(omega, M[3:, 3:] @ omega), atol=1e-15)
    assert nu @ gyro == pytest.approx(0.0, abs=1e-14)  # gyroscopic torque does no work


def test_gravity_and_contact_wrenches():
    np.testing.assert_allclose(gravity_wrench(PLATE), [0, 0, -PLATE.mass_kg * G, 0, 0, 0])
    np.testing.assert_allclose(gravity_wrench(PLATE, (1.0, 0.0, 0.0))[:3], [PLATE.mass_kg, 0, 0])
    r = np.array([0.0, 0.0, -0.2])
    # a vertical push straight below B has no moment; a forward force below B gives a negative
    # moment about +y
    np.testing.assert_allclose(wheel_contact_wrench([0, 0, 600.0], r), [0, 0, 600, 0, 0, 0])
    np.testing.assert_allclose(wheel_contact_wrench([50.0, 0, 0], r), [50, 0, 0, 0, -10.0, 0])


def test_external_wrench_enters_forward_dynamics():
    f = inverse_dynamics(GEOM, PLATE, NEUTRAL, np.zeros(6), np.zeros(6))
    w = wheel_contact_wrench([0, 0, PLATE.mass_kg * G], [0, 0, -0.2])
    acc = forward_dynamics(GEOM, PLATE, NEUTRAL, np.zeros(6), f, wrench_ext=w)
    np.testing.assert_allclose(acc, [0, 0, G, 0, 0, 0], atol=1e-12)


def test_inverse_dynamics_on_singular_leg_raises():
    angles = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    geom = leg_geometry(0.4, 0.4, 1.0, angles, angles)
    assert np.linalg.matrix_rank(jacobian(geom, geom.neutral_pose())) < 6
    with pytest.raises(KinematicsError, match="singular"):
        inverse_dynamics(geom, PLATE, geom.neutral_pose(), np.zeros(6), np.zeros(6))


def test_base_compliance_is_the_free_bodys_acceleration_at_the_point():
    # Newton-Euler of a free rigid body, written out: a wrench (F, tau) at r from the CoM gives
    # a = F/m, alpha = I^-1 (tau + r x F), and the point accelerates with a + alpha x r
    rng = np.random.default_rng(3)
    m, inertia = 227.1, (14.43, 29.57, 39.37)
    for _ in range(20):
        r = rng.normal(0, 0.6, 3)
        F, tau = rng.normal(0, 100, 3), rng.normal(0, 30, 3)
        alpha = (tau + np.cross(r, F)) / np.array(inertia)
        want = np.concatenate([F / m + np.cross(alpha, r), alpha])
        L = base_compliance(m, inertia, r)
        np.testing.assert_allclose(L @ np.concatenate([F, tau]), want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(L, L.T, atol=1e-15)  # a compliance: symmetric, positive
        assert np.linalg.eigvalsh(L).min() > 0


def test_base_compliance_of_the_robots_body_under_a_plate():
    # 1.15 m below the CoM a lateral force rolls the body: the body moves the point 60 % as much
    # as the plate's own mass does (the share the inertial-base model leaves out)
    L = base_compliance(227.1, (14.43, 29.57, 39.37), np.array([0.0, 0.0, -1.151]))
    assert L[1, 1] == pytest.approx(1 / 227.1 + 1.151**2 / 14.43, rel=1e-12)
    assert 0.5 < L[1, 1] * PLATE.mass_kg < 0.7
    assert L[3, 1] == pytest.approx(1.151 / 14.43, rel=1e-12)  # +Y below the CoM rolls it +X
