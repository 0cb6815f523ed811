"""firmware/estimator.py: pose by FK, twist through the Jacobian, external wrench by Eq. (10)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware.dynamics import forward_dynamics, inverse_dynamics
from firmware.estimator import EstimatorParams, LegEstimator
from firmware.kinematics import inverse_kinematics, jacobian
from firmware.params import load_params
from firmware.rotation import euler_rate_matrix_inv

P = load_params()
GEOM, PLATE = P.geometry, P.plate
DT = 3e-3


def _plate_trajectory(forces_of_t, n: int, sub: int = 30):
    """Integrate the nominal plate under strut forces f(t) (fine steps); sensor readings at DT."""
    q, nu = GEOM.neutral_pose(), np.zeros(6)
    h = DT / sub
    out = []
    for k in range(n):
        L, _ = inverse_kinematics(GEOM, q)
        f = forces_of_t(k * DT)
        out.append((L, jacobian(GEOM, q).T @ nu, f, q.copy(), nu.copy()))
        for j in range(sub):
            fj = forces_of_t(k * DT + j * h)
            nu = nu + h * forward_dynamics(GEOM, PLATE, q, nu, fj)
            q = q + h * np.concatenate([nu[:3], euler_rate_matrix_inv(*q[3:]) @ nu[3:]])
    return out


def test_pose_twist_and_zero_external_wrench_while_accelerating():
    """A hanging plate pushed around by its struts alone: w_ext ≈ 0, even while forces swing."""
    f0 = inverse_dynamics(GEOM, PLATE, GEOM.neutral_pose(), np.zeros(6), np.zeros(6))
    swing = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.8])

    def forces(t):
        return f0 + 15.0 * np.sin(2 * np.pi * 8.0 * t) * swing

    est = LegEstimator(GEOM, PLATE, EstimatorParams(wrench_cutoff_hz=40.0, fk_max_iter=30))
    worst = np.zeros(6)
    for k, (L, Ld, f, q, nu) in enumerate(_plate_trajectory(forces, 80)):
        e = est.update(L, Ld, f, True, DT)
        assert e.valid and e.fk_status == "converged"
        np.testing.assert_allclose(e.pose, q, atol=1e-9)
        np.testing.assert_allclose(e.twist, nu, atol=1e-9)
        if k > 20:
            worst = np.maximum(worst, np.abs(e.wrench_ext))
    # the inertial term cancels the struts' swing (15 N per strut would show as ~20 N unbalanced);
    # what is left is the finite-difference / mean-force mismatch of a smooth 8 Hz motion
    assert worst[:3].max() < 0.05 and worst[3:].max() < 0.01, worst


def test_support_force_of_a_static_push_from_below():
    """Struts holding the plate against an upward ground force: w_ext (z) is that force."""
    ground = np.array([0.0, 0.0, 300.0, 0.0, 0.0, 0.0])
    q = GEOM.neutral_pose()
    f = inverse_dynamics(GEOM, PLATE, q, np.zeros(6), np.zeros(6), wrench_ext=ground)
    L, _ = inverse_kinematics(GEOM, q)
    est = LegEstimator(GEOM, PLATE, EstimatorParams(wrench_cutoff_hz=40.0, fk_max_iter=30))
    for _ in range(5):
        e = est.update(L, np.zeros(6), f, True, DT)
    assert e.support_force == pytest.approx(300.0, abs=1e-6)
    np.testing.assert_allclose(e.wrench_ext, ground, atol=1e-6)


def test_invalid_sensors_are_never_an_estimate():
    est = LegEstimator(GEOM, PLATE, EstimatorParams(wrench_cutoff_hz=40.0, fk_max_iter=30))
    L, _ = inverse_kinematics(GEOM, GEOM.neutral_pose())
    e = est.update(L, np.zeros(6), np.zeros(6), False, DT)
    assert not e.valid and e.fk_status == "sensors_invalid"
    e = est.update(L, np.zeros(6), np.zeros(6), True, DT)
    assert e.valid


@pytest.mark.parametrize("kind", ["array", "list", "float32"])
def test_fill_msg_gives_plain_floats_of_the_estimate(kind):
    """The message holds Python floats (JSON-able) equal to the estimate's values, whatever the
    reading's container."""
    est = LegEstimator(GEOM, PLATE, EstimatorParams(wrench_cutoff_hz=40.0, fk_max_iter=30))
    lengths, _ = inverse_kinematics(GEOM, GEOM.neutral_pose())
    forces = np.linspace(-50.0, 50.0, 6)
    conv = {"array": np.asarray, "list": lambda a: np.asarray(a).tolist(),
            "float32": lambda a: np.asarray(a, dtype=np.float32)}[kind]
    est.update(conv(lengths), np.zeros(6), conv(forces), True, 3e-3)
    msg: dict = {}
    est.fill_msg(msg)
    for key, want in (("strut_lengths", conv(lengths)), ("strut_forces", conv(forces))):
        assert all(type(v) is float for v in msg[key])
        assert msg[key] == [float(v) for v in want]
