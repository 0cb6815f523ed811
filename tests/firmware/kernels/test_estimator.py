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
