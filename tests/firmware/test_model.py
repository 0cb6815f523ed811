"""firmware/model.py: LTV model of Eqs. (11)-(12), exact ZOH discretisation, numpy expm."""

import math

import numpy as np
import pytest

from firmware.dynamics import (
    base_compliance,
    forward_dynamics,
    inverse_dynamics,
    wheel_contact_wrench,
)
from firmware.kinematics import jacobian
from firmware.model import (
    C_OUTPUT,
    BaseBody,
    LtvModel,
    continuous_model,
    discretize,
    expm,
)
from firmware.params import load_params
from firmware.rotation import euler_rate_matrix_inv, rotation_matrix

P = load_params()
GEOM, PLATE = P.geometry, P.plate
Q0 = GEOM.neutral_pose() + np.array([0.03, -0.02, 0.04, 0.08, -0.06, 0.05])
NU0 = np.array([0.2, -0.1, 0.05, 0.8, -0.5, 0.6])


def _xdot(q, nu, f, w=None):
    """The nonlinear plant: p' = v, euler' = T^-1 omega, nu' = Eq. (10)."""
    return np.concatenate([nu[:3], euler_rate_matrix_inv(*q[3:]) @ nu[3:],
                           forward_dynamics(GEOM, PLATE, q, nu, f, wrench_ext=w)])


@pytest.mark.parametrize("scale", [1e-3, 0.1, 0.5, 1.5, 4.0, 40.0])  # every Pade degree + scaling
def test_expm_matches_eigendecomposition_of_symmetric_matrix(scale):
    rng = np.random.default_rng(3)
    S = rng.normal(size=(7, 7))
    S = (S + S.T) * scale / np.abs(S + S.T).sum(axis=0).max()
    lam, V = np.linalg.eigh(S)
    expected = V @ np.diag(np.exp(lam)) @ V.T
    np.testing.assert_allclose(expm(S), expected, rtol=1e-13 * max(1.0, scale), atol=1e-14)


@pytest.mark.parametrize("theta", [0.01, 1.0, 3.0, 20.0])
def test_expm_of_rotation_generator_is_rotation(theta):
    E = expm(np.array([[0.0, -theta], [theta, 0.0]]))
    c, s = math.cos(theta), math.sin(theta)
    np.testing.assert_allclose(E, [[c, -s], [s, c]], atol=1e-13 * max(1.0, theta))


def test_expm_of_nilpotent_and_inverse():
    N = np.array([[0.0, 2.0, 3.0], [0.0, 0.0, 4.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(expm(N), np.eye(3) + N + N @ N / 2, atol=1e-14)
    rng = np.random.default_rng(4)
    A = rng.normal(size=(5, 5)) * 2
    np.testing.assert_allclose(expm(A) @ expm(-A), np.eye(5), atol=1e-10)
    with pytest.raises(ValueError):
        expm(np.array([[np.nan]]))


def test_continuous_model_equals_nonlinear_dynamics_at_its_point():
    f = inverse_dynamics(GEOM, PLATE, Q0, NU0, np.zeros(6)) + np.array([5, -3, 2, 1, -4, 6.0])
    w = wheel_contact_wrench([10.0, -5.0, 300.0], [0.0, 0.0, -0.2])
    m = continuous_model(GEOM, PLATE, Q0, NU0, wrench_ext=w)
    x = np.concatenate([Q0, NU0])
    np.testing.assert_allclose(m.A @ x + m.B @ f + m.c, _xdot(Q0, NU0, f, w), atol=1e-12)
    assert m.A.shape == (12, 12) and m.B.shape == (12, 6) and m.c.shape == (12,)
    np.testing.assert_allclose(m.A[:, :6], 0)  # no pose feedback in Eq. (11)
    np.testing.assert_allclose(m.c[:6], 0)
    np.testing.assert_allclose(C_OUTPUT @ x, Q0)


def test_the_body_share_is_the_plates_acceleration_relative_to_the_moving_base():
    # the plate (Eq. 10) minus the body's point under B (free body, reaction -J f): the model's
    # twist rows answer a change of strut force with both; at f = f_m they equal Eq. (11)
    body = BaseBody(227.1, (14.43, 29.57, 39.37), -0.175, 1.0)
    f_m = inverse_dynamics(GEOM, PLATE, Q0, NU0, np.zeros(6))
    df = np.array([30.0, -20.0, 10.0, 40.0, -25.0, 5.0])
    base = continuous_model(GEOM, PLATE, Q0, NU0)
    m = continuous_model(GEOM, PLATE, Q0, NU0, body=body, strut_forces=f_m)
    x = np.concatenate([Q0, NU0])
    J = jacobian(GEOM, Q0, rotation_matrix(*Q0[3:]))
    r = Q0[:3] + np.array([0.0, 0.0, -0.175])
    body_acc = base_compliance(227.1, (14.43, 29.57, 39.37), r) @ (-J @ df)
    want = _xdot(Q0, NU0, f_m + df)
    want[6:] -= body_acc
    np.testing.assert_allclose(m.A @ x + m.B @ (f_m + df) + m.c, want, atol=1e-12)
    np.testing.assert_allclose(m.A @ x + m.B @ f_m + m.c, base.A @ x + base.B @ f_m + base.c,
                               atol=1e-12)
    # share 2: twice the body's compliance; share 0: the inertial base exactly
    m2 = continuous_model(GEOM, PLATE, Q0, NU0, body=BaseBody(227.1, (14.43, 29.57, 39.37),
                                                                  -0.175, 2.0), strut_forces=f_m)
    np.testing.assert_allclose(m2.B - base.B, 2.0 * (m.B - base.B), atol=1e-12)
    m0 = continuous_model(GEOM, PLATE, Q0, NU0, body=BaseBody(227.1, (1.0, 1.0, 1.0), 0.0, 0.0),
                          strut_forces=f_m)
    np.testing.assert_array_equal(m0.B, base.B)


def test_zoh_of_double_integrator_is_exact():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    d = discretize(LtvModel(A, np.array([[0.0], [2.0]]), np.array([0.0, -9.81])), 0.01)
    np.testing.assert_allclose(d.Ad, [[1, 0.01], [0, 1]], atol=1e-16)
    np.testing.assert_allclose(d.Bd, [[2 * 0.01**2 / 2], [2 * 0.01]], atol=1e-16)
    np.testing.assert_allclose(d.cd, [-9.81 * 0.01**2 / 2, -9.81 * 0.01], atol=1e-16)
    assert d.dt_s == 0.01
    with pytest.raises(ValueError):
        discretize(LtvModel(A, np.zeros((2, 1)), np.zeros(2)), 0.0)


def test_discrete_model_reproduces_nonlinear_integration_over_5ms():
    """One 5 ms ZOH step against RK4 (50 x 0.1 ms) of the nonlinear plant, constant forces.

    Tolerance: the frozen model is exact at t = 0 (test above); its error comes from T^-1(euler),
    J_p and R drifting while the plate turns at |omega| ~ 1.1 rad/s. The Euler-rate error grows
    like |omega| * (|omega| t), so the pose error is about 1/2 |omega|^2 t^2 = 1.6e-5 rad; the
    strut directions turn by |omega| t ~ 5.5 mrad, so the acceleration error reaches about
    5.5e-3 * |J f| / m ~ 0.06 m/s^2 and the velocity error about 1.5e-4 m/s. Tolerances 2e-5 and
    3e-4 are those estimates with a little margin; a forward-Euler step or a model without the
    affine gravity term both fail them (asserted below), so the test can tell a wrong model.
    """
    f = inverse_dynamics(GEOM, PLATE, Q0, np.zeros(6), np.zeros(6)) + np.array(
        [20, -15, 10, -5, 25, -30.0]
    )
    x0 = np.concatenate([Q0, NU0])
    x, h = x0.copy(), 1e-4
    def xdot(x):
        return _xdot(x[:6], x[6:], f)
    for _ in range(50):
        k1 = xdot(x)
        k2 = xdot(x + h / 2 * k1)
        k3 = xdot(x + h / 2 * k2)
        k4 = xdot(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    m = continuous_model(GEOM, PLATE, Q0, NU0)
    d = discretize(m, 5e-3)
    err = d.Ad @ x0 + d.Bd @ f + d.cd - x
    assert np.abs(err[:6]).max() < 2e-5
    assert np.abs(err[6:]).max() < 3e-4
    assert np.abs(x - x0)[:6].max() > 100 * 2e-5  # the plate really moved
    euler_step = x0 + 5e-3 * (m.A @ x0 + m.B @ f + m.c) - x
    assert np.abs(euler_step[:6]).max() > 2e-5
    no_gravity = discretize(LtvModel(m.A, m.B, 0 * m.c), 5e-3)
    err_ng = no_gravity.Ad @ x0 + no_gravity.Bd @ f + no_gravity.cd - x
    assert np.abs(err_ng[6:]).max() > 3e-4
