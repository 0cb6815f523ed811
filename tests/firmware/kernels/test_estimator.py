"""firmware/kernels/estimator.py and the compiled `LegEstimator.update` against the numpy
reference `LegEstimator(compiled=False)`: pose, twist, filtered external wrench.

Tolerance: 1e-12 relative to each vector's size (floor 1 in its unit), along a random motion with
noisy forces, through invalid sensors, an FK failure and a reset; FK iterations equal
whenever FK converges.
"""

import numpy as np
import pytest

from firmware.errors import KinematicsError
from firmware.estimator import LegEstimator
from firmware.kinematics import inverse_kinematics
from firmware.params import load_params


def _pair():
    p = load_params()
    return (LegEstimator(p.geometry, p.plate, p.estimator),
            LegEstimator(p.geometry, p.plate, p.estimator, compiled=False), p.geometry)


def _same(ea, eb):
    for f in ("pose", "twist", "wrench_ext"):
        va, vb = getattr(ea, f), getattr(eb, f)
        assert np.abs(va - vb).max() <= 1e-12 * max(1.0, np.abs(vb).max()), f
    assert (ea.valid, ea.fk_status) == (eb.valid, eb.fk_status)
    if ea.fk_status == "converged":  # (where Newton wanders off, rounding picks the step it fails)
        assert ea.fk_iterations == eb.fk_iterations
    assert abs(ea.support_force - eb.support_force) <= 1e-12 * max(1.0, abs(eb.support_force))


def test_the_compiled_estimate_matches_the_reference_along_a_motion():
    a, b, g = _pair()
    rng = np.random.default_rng(9)
    q = g.neutral_pose()
    for k in range(400):
        q = q + rng.normal(0, [1e-3] * 3 + [3e-3] * 3)
        lengths = inverse_kinematics(g, q)[0]
        vel = rng.normal(0, 0.05, 6)
        forces = rng.normal(-100.0, 30.0, 6)
        valid = k % 97 != 50  # an invalid cycle now and then
        if k == 200:
            lengths = lengths * np.array([3.0, 0.1, 3.0, 0.1, 3.0, 0.1])  # FK cannot converge
        if k == 300:
            a.reset(q)
            b.reset(q)
        _same(a.update(lengths, vel, forces, valid, 0.003),
              b.update(lengths, vel, forces, valid, 0.003))


@pytest.mark.parametrize("bad", [np.nan, 0.0, -1.0, np.inf])
def test_non_physical_lengths_raise_like_the_reference(bad):
    a, b, g = _pair()
    lengths = inverse_kinematics(g, g.neutral_pose())[0]
    lengths[2] = bad
    for est in (a, b):
        with pytest.raises(KinematicsError, match="finite and positive"):
            est.update(lengths, np.zeros(6), np.zeros(6), True, 0.003)


def _bank(n):
    from firmware.estimator import EstimatorBank

    p = load_params()
    legs = [LegEstimator(p.geometry, p.plate, p.estimator) for _ in range(n)]
    readings = np.zeros((n, 3, 6))
    return EstimatorBank(legs, readings), readings, p


def test_the_bank_steps_every_leg_bit_for_bit_as_its_own_estimator():
    n = 3
    bank, readings, p = _bank(n)
    alone = [LegEstimator(p.geometry, p.plate, p.estimator) for _ in range(n)]
    refs = [LegEstimator(p.geometry, p.plate, p.estimator, compiled=False) for _ in range(n)]
    g = p.geometry
    rng = np.random.default_rng(11)
    qs = [g.neutral_pose() for _ in range(n)]
    ok = np.ones(n, dtype=bool)
    for k in range(300):
        for i in range(n):
            qs[i] = qs[i] + rng.normal(0, [1e-3] * 3 + [3e-3] * 3)
            readings[i, 0] = inverse_kinematics(g, qs[i])[0]
            readings[i, 1] = rng.normal(0, 0.05, 6)
            readings[i, 2] = rng.normal(-100.0, 30.0, 6)
            ok[i] = (k + 31 * i) % 53 != 7  # an invalid leg now and then
        if k == 120:
            readings[1, 0] *= np.array([3.0, 0.1, 3.0, 0.1, 3.0, 0.1])  # leg 1: FK fails
        if k == 200:
            bank.legs[2].reset(qs[2])
            alone[2].reset(qs[2])
            refs[2].reset(qs[2])
        bank.update(ok, 0.003)
        for i in range(n):
            a = alone[i].update(readings[i, 0].copy(), readings[i, 1].copy(),
                                readings[i, 2].copy(), bool(ok[i]), 0.003)
            b = bank.legs[i].est
            for f in ("pose", "twist", "wrench_ext", "lengths", "strut_forces"):
                assert np.array_equal(getattr(a, f), getattr(b, f)), (k, i, f)
            assert (a.valid, a.fk_status, a.fk_iterations, a.support_force) == (
                b.valid, b.fk_status, b.fk_iterations, b.support_force), (k, i)
            _same(b, refs[i].update(readings[i, 0], readings[i, 1], readings[i, 2],
                                    bool(ok[i]), 0.003))


def test_the_bank_raises_at_the_first_bad_leg_and_leaves_the_later_ones():
    bank, readings, p = _bank(3)
    lengths = inverse_kinematics(p.geometry, p.geometry.neutral_pose())[0]
    readings[:, 0] = lengths
    readings[1, 0, 2] = np.nan
    before = bank.legs[2].est.fk_status
    with pytest.raises(KinematicsError, match="finite and positive"):
        bank.update(np.ones(3, dtype=bool), 0.003)
    assert bank.legs[0].est.valid and bank.legs[2].est.fk_status == before


def test_the_bank_refuses_readings_of_the_wrong_shape():
    from firmware.estimator import EstimatorBank

    p = load_params()
    legs = [LegEstimator(p.geometry, p.plate, p.estimator) for _ in range(2)]
    with pytest.raises(ValueError, match="readings"):
        EstimatorBank(legs, np.zeros((3, 3, 6)))
