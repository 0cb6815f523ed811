"""firmware/kernels/linalg.py against numpy.linalg (random and singular systems)."""

import numpy as np

from firmware.kernels.linalg import inverse_into, solve_into


def test_solve_and_inverse_match_numpy_on_random_systems():
    rng = np.random.default_rng(11)
    piv = np.zeros(6, dtype=np.int64)
    for _ in range(200):
        a = rng.normal(size=(6, 6))
        b = rng.normal(size=6)
        x = np.zeros(6)
        assert solve_into(a, b, x, np.zeros((6, 6)), piv)
        assert np.allclose(x, np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)
        inv = np.zeros((6, 6))
        assert inverse_into(a, inv, np.zeros((6, 6)), np.zeros(6), piv)
        assert np.allclose(inv, np.linalg.inv(a), rtol=1e-10, atol=1e-12)


def test_an_exactly_singular_matrix_is_reported_not_solved():
    a = np.ones((6, 6))
    piv = np.zeros(6, dtype=np.int64)
    assert not solve_into(a, np.ones(6), np.zeros(6), np.zeros((6, 6)), piv)
    assert not inverse_into(np.zeros((6, 6)), np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6),
                            piv)
    nan = np.eye(6)
    nan[2, 2] = np.nan
    assert not solve_into(nan, np.ones(6), np.zeros(6), np.zeros((6, 6)), piv)
