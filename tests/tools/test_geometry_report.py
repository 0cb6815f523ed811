"""tools/geometry_report.py: workspace ranges and the force-limited minimum step time."""

import math

import numpy as np
import pytest

from firmware.dynamics import inverse_dynamics
from firmware.params import load_params
from tools.geometry_report import (
    WORKSPACE_HALF_RANGES,
    accel_limits,
    constant_accel_step_time,
    min_step_time,
    phase_plane_profile,
    workspace_poses,
    workspace_ranges,
)

P = load_params()
GEOM, PLATE = P.geometry, P.plate


def test_phase_plane_with_constant_limits_is_bang_bang():
    d, a, b = 0.15, 40.0, 10.0
    x = np.linspace(0.0, d, 3001)
    v, t = phase_plane_profile(x, np.full_like(x, a), np.full_like(x, b))
    assert t[-1] == pytest.approx(constant_accel_step_time(d, a, b), rel=1e-9)
    # switch where accelerating from rest meets decelerating to rest: a x = b (d - x)
    assert x[np.argmax(v)] == pytest.approx(d * b / (a + b), abs=d / 3000)
    assert v.max() == pytest.approx(math.sqrt(2 * a * d * b / (a + b)), rel=1e-3)


def test_symmetric_rise_time_formula():
    d, a = 0.15, 50.0
    x = np.linspace(0.0, d, 4001)
    _, t = phase_plane_profile(x, np.full_like(x, a), np.full_like(x, a))
    t10, t90 = np.interp([0.1 * d, 0.9 * d], x, t)
    expected = 2 * math.sqrt(d / a) * (1 - math.sqrt(0.2))  # x = a t^2 / 2 up to half way
    assert t90 - t10 == pytest.approx(expected, rel=1e-4)


def test_accel_limit_puts_one_strut_exactly_at_the_force_limit():
    for x in (0.0, 0.07, 0.15):
        a_min, a_max, f_static = accel_limits(GEOM, PLATE, x, 700.0)
        q = GEOM.neutral_pose() + np.array([x, 0, 0, 0, 0, 0])
        for a in (a_min, a_max):
            f = inverse_dynamics(GEOM, PLATE, q, np.zeros(6), np.array([a, 0, 0, 0, 0, 0]))
            assert np.abs(f).max() == pytest.approx(700.0, rel=1e-9)
        f_hold = inverse_dynamics(GEOM, PLATE, q, np.zeros(6), np.zeros(6))
        np.testing.assert_allclose(f_static, f_hold, atol=1e-10)
        assert a_min < 0 < a_max


def test_min_step_time_lies_between_constant_limit_bounds():
    res = min_step_time(GEOM, PLATE, 0.15, 700.0, n_points=401)
    limits = [accel_limits(GEOM, PLATE, x, 700.0) for x in np.linspace(0, 0.15, 401)]
    acc = np.array([lim[1] for lim in limits])
    dec = -np.array([lim[0] for lim in limits])
    fastest = constant_accel_step_time(0.15, acc.max(), dec.max())
    slowest = constant_accel_step_time(0.15, acc.min(), dec.min())
    assert fastest <= res["min_time_s"] <= slowest
    assert 0 < res["rise_time_10_90_s"] < res["min_time_s"]
    assert res["peak_accel_mps2"] == pytest.approx(acc.max())


def test_workspace_sampling_is_seeded_and_covers_corners():
    a = workspace_poses(GEOM, n_random=10, seed=7)
    b = workspace_poses(GEOM, n_random=10, seed=7)
    np.testing.assert_array_equal(a, b)
    offsets = a - GEOM.neutral_pose()
    np.testing.assert_allclose(np.abs(offsets).max(axis=0), WORKSPACE_HALF_RANGES)
    assert len(a) == 3**6 + 10
    ws = workspace_ranges(GEOM, n_random=10, seed=7)
    assert ws["cond_min"] <= ws["cond_neutral"] <= ws["cond_max"] < 100
    assert ws["stroke_m"] == pytest.approx(ws["length_max_m"] - ws["length_min_m"])
