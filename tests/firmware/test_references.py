"""firmware/references.py: step, shaped step, sine, Bezier swing, hold (pure in integer time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware.references import (
    NEUTRAL_POSE,
    BezierSwing,
    Hold,
    PreMove,
    ShapedStep,
    Sine,
    Step,
    time_optimal_duration,
)

BASE = np.array(NEUTRAL_POSE)
MS = 1_000_000


def test_step_hold_and_preview():
    s = Step("x", 0.15, t0_ns=10 * MS)
    np.testing.assert_array_equal(s.sample(10 * MS - 1), BASE)
    np.testing.assert_allclose(s.sample(10 * MS), BASE + np.array([0.15, 0, 0, 0, 0, 0]))
    pv = s.preview(9 * MS, MS // 2, 4)
    assert pv.shape == (4, 6)
    np.testing.assert_allclose(pv[:, 0], [0.0, 0.0, 0.15, 0.15])
    np.testing.assert_array_equal(Hold().preview(123, 5, 3), np.tile(BASE, (3, 1)))


def test_shaped_step_respects_limits_and_reaches_target():
    a_max, v_max = 60.0, 1.2
    s = ShapedStep("x", 0.15, a_max, v_max, t0_ns=5 * MS)
    dt = 1e-4
    t = np.arange(0, 0.5, dt)
    x = np.array([s.sample(5 * MS + round(ti * 1e9))[0] for ti in t])
    v = np.diff(x) / dt
    a = np.diff(v) / dt
    assert np.abs(v).max() <= v_max * (1 + 1e-9)
    assert np.abs(a).max() <= a_max * (1 + 1e-6)
    assert np.abs(v).max() == pytest.approx(v_max, rel=1e-3)  # cruise reached
    assert x[-1] == pytest.approx(0.15)
    # the time-optimal duration: 2 v/a + (d - v²/a)/v
    assert s.duration_s == pytest.approx(2 * 1.2 / 60 + (0.15 - 1.2**2 / 60) / 1.2)
    end = 5 * MS + round(s.duration_s * 1e9)
    assert s.sample(end)[0] == pytest.approx(0.15)
    assert s.sample(end - 2 * MS)[0] < 0.15 - 1e-5
    # triangular profile when v_max is not reached, and a negative step
    assert time_optimal_duration(-0.01, 10.0, 60.0) == pytest.approx(2 * math.sqrt(0.01 / 60))
    assert ShapedStep("pitch", -0.1, 10.0, 5.0).sample(10**9)[4] == pytest.approx(-0.1)


def test_sine():
    s = Sine("pitch", 0.15, 2.0, t0_ns=0)
    assert s.sample(125 * MS)[4] == pytest.approx(0.15)  # quarter period of 2 Hz
    assert s.sample(250 * MS)[4] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(s.sample(10**12 + 125 * MS)[4], 0.15)  # no drift at large t


def test_bezier_hits_a_c_arch_and_zero_end_velocities():
    b = BezierSwing()  # 0.32 m chord, 0.08 m arch, 3 s
    A = b.sample(0)
    C = b.sample(3_000_000_000)
    np.testing.assert_allclose(A, BASE + np.array([-0.16, 0, 0, 0, 0, 0]), atol=1e-15)
    np.testing.assert_allclose(C, BASE + np.array([0.16, 0, 0, 0, 0, 0]), atol=1e-15)
    assert np.linalg.norm(C - A) == pytest.approx(0.32)
    mid = b.sample(1_500_000_000)
    assert mid[2] - BASE[2] == pytest.approx(0.08)  # arch height at the midpoint
    assert mid[0] == pytest.approx(0.0)
    ts = np.linspace(0, 3e9, 3001).astype(np.int64)
    z = np.array([b.sample(int(t))[2] for t in ts]) - BASE[2]
    assert z.max() == pytest.approx(0.08) and z.min() >= -1e-15  # furthest point, above AC
    h = 1_000_000  # 1 ms
    for t in (0, 3_000_000_000):
        v = (b.sample(t + h) - b.sample(t - h)) / 2e-3
        assert np.abs(v).max() < 1e-6
    np.testing.assert_array_equal(b.sample(-5), A)
    np.testing.assert_array_equal(b.sample(4_000_000_000), C)


def test_bad_arguments():
    with pytest.raises(ValueError):
        Step("w", 1.0)
    with pytest.raises(ValueError):
        ShapedStep("x", 0.1, 0.0, 1.0)
    with pytest.raises(ValueError):
        Sine("x", 0.1, 0.0)


def test_premove_joins_neutral_to_the_swing_start_smoothly():
    from firmware.references import PreMove

    swing = BezierSwing(t0_ns=500 * MS)
    ref = PreMove(swing, 50 * MS, 500 * MS)
    np.testing.assert_array_equal(ref.sample(0), BASE)
    np.testing.assert_array_equal(ref.sample(50 * MS), BASE)
    a = swing.sample(500 * MS)
    assert a[0] == pytest.approx(BASE[0] - 0.16)
    np.testing.assert_allclose(ref.sample(500 * MS - 1), a, atol=1e-12)
    for t in (500 * MS, 900 * MS, 3_600 * MS):
        np.testing.assert_array_equal(ref.sample(t), swing.sample(t))
    # rest to rest: velocity ~0 at both ends, peak 1.875 d / T at the middle (quintic)
    ts = np.arange(50 * MS, 500 * MS + 1, MS)
    x = np.array([ref.sample(int(t))[0] for t in ts])
    v = np.diff(x) / 1e-3
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3
    assert np.abs(v).max() == pytest.approx(1.875 * 0.16 / 0.45, rel=1e-3)
    assert np.all(np.diff(x) <= 0)  # monotonic: never overshoots A
    np.testing.assert_allclose(ref.preview(400 * MS, MS, 3)[2], ref.sample(402 * MS))
    with pytest.raises(ValueError):
        PreMove(swing, 5 * MS, 5 * MS)


@pytest.mark.parametrize(
    "ref",
    [
        Step("z", 0.05, t0_ns=7 * MS),
        ShapedStep("x", 0.15, 3.0, 0.5, t0_ns=5 * MS),
        Sine("pitch", 0.05, 2.0, 0.3, t0_ns=4 * MS),
        BezierSwing(t0_ns=10 * MS),
        PreMove(BezierSwing(t0_ns=500 * MS), 100 * MS, 500 * MS),
        PreMove(Sine("x", 0.01, 3.0), 2 * MS, 40 * MS),
    ],
    ids=lambda r: type(r).__name__,
)
def test_vectorised_preview_is_sample_bit_for_bit(ref):
    """preview (array arithmetic) == sample at every k, exactly, across every segment edge."""
    rng = np.random.default_rng(7)
    cases = [(t0, dt, n) for t0, dt, n in ((-3 * MS, MS, 40), (499 * MS, 1, 3), (0, 3 * MS, 1))]
    cases += [
        (int(rng.integers(-50 * MS, 4000 * MS)), int(rng.integers(1, 20 * MS)),
         int(rng.integers(1, 40)))
        for _ in range(200)
    ]
    for t, dt, n in cases:
        got = ref.preview(t, dt, n)
        want = np.array([ref.sample(t + k * dt) for k in range(n)])
        assert got.shape == (n, 6)
        assert got.tobytes() == want.tobytes(), (t, dt, n)
