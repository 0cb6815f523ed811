"""firmware/rotation.py: Eq. (1) rotation matrix, Euler-rate map, skew, inverse of Eq. (1)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.errors import KinematicsError
from firmware.rotation import (
    euler_from_matrix,
    euler_rate_matrix,
    euler_rate_matrix_inv,
    rotation_matrix,
    skew,
)

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_ok = st.floats(-1.5, 1.5, allow_nan=False)


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@given(angle, angle, angle)
def test_rotation_is_zyx_composition(roll, pitch, yaw):
    R = rotation_matrix(roll, pitch, yaw)
    np.testing.assert_allclose(R, _rz(yaw) @ _ry(pitch) @ _rx(roll), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_rotation_single_axes_turn_the_right_way():
    # a positive roll turns +y towards +z; a positive yaw turns +x towards +y
    np.testing.assert_allclose(rotation_matrix(math.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1],
                               atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(0, math.pi / 2, 0) @ [0, 0, 1], [1, 0, 0],
                               atol=1e-15)


@settings(max_examples=50)
@given(angle, pitch_ok, angle, st.tuples(*[st.floats(-2, 2)] * 3))
def test_euler_rate_matrix_matches_derivative_of_R(roll, pitch, yaw, rates):
    e = np.array([roll, pitch, yaw])
    de = np.array(rates)
    h = 1e-6
    Rdot = (rotation_matrix(*(e + h * de)) - rotation_matrix(*(e - h * de))) / (2 * h)
    W = Rdot @ rotation_matrix(*e).T  # skew(omega) for omega in A
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(euler_rate_matrix(*e) @ de, omega, atol=1e-8)
    np.testing.assert_allclose(euler_rate_matrix_inv(*e) @ euler_rate_matrix(*e), np.eye(3),
                               atol=1e-9)


def test_euler_rate_inverse_refuses_gimbal_lock():
    with pytest.raises(KinematicsError, match="gimbal lock"):
        euler_rate_matrix_inv(0.1, math.pi / 2, 0.2)


def test_skew_is_cross_product():
    rng = np.random.default_rng(1)
    v, w = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w), atol=1e-15)
    np.testing.assert_allclose(skew(v), -skew(v).T)


@given(angle, st.floats(-1.55, 1.55), angle)
def test_euler_from_matrix_inverts_eq1(roll, pitch, yaw):
    got = euler_from_matrix(rotation_matrix(roll, pitch, yaw))
    np.testing.assert_allclose(rotation_matrix(*got), rotation_matrix(roll, pitch, yaw),
                               atol=1e-12)
    assert got[1] == pytest.approx(pitch, abs=1e-9)


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_euler_from_matrix_at_gimbal_lock_gives_same_rotation(pitch):
    R = rotation_matrix(0.3, pitch, -0.4)
    got = euler_from_matrix(R)
    assert got[2] == 0.0
    np.testing.assert_allclose(rotation_matrix(*got), R, atol=1e-12)
