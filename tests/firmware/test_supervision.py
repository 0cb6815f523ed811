"""firmware/supervision.py: one test per rule, each failing when its rule is broken."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from firmware.supervision import (
    Debounce,
    ForceTracking,
    LengthRateConsistency,
    RangeCheck,
    RateCheck,
    StuckSignal,
)

T = 0.003
Q = 1e-6  # encoder quantum, m (hal/wheelleg.dbc strut_length)


def test_range_check_flags_outside_and_nan_only():
    r = RangeCheck(np.full(4, 0.5), np.full(4, 1.5))
    got = r.update(np.array([0.5, 1.5, 1.5000001, np.nan]))
    assert got.tolist() == [False, False, True, True]
    assert r.update(np.array([0.4999, 1.0, 1.0, 1.0])).tolist() == [True, False, False, False]
    with pytest.raises(ValueError):
        RangeCheck(np.ones(2), np.zeros(2))


def test_rate_check_passes_the_top_speed_and_flags_a_jump():
    r = RateCheck(np.full(2, 0.5), T, margin=Q)  # 0.5 m/s top speed -> 1.5 mm per cycle
    assert not r.update(np.array([1.0, 1.0])).any()  # first cycle: nothing to compare
    assert not r.update(np.array([1.0015, 0.9985])).any()
    assert r.update(np.array([1.0015 + 0.0016, 0.9985])).tolist() == [True, False]
    assert r.update(np.array([np.nan, 0.9985])).tolist() == [True, False]
    r.reset()
    assert not r.update(np.array([5.0, 5.0])).any()


def test_length_rate_consistency_sees_a_frozen_length_and_a_jump():
    c = LengthRateConsistency(3, T, tol_m=20 * Q)
    v = np.array([0.1, 0.1, 0.0])
    L = np.array([1.0, 1.0, 1.0])
    c.update(L, v)
    # strut 0 moves as its velocity says; strut 1's length is frozen; strut 2 jumps 1 mm at v=0
    got = c.update(np.array([1.0 + 0.1 * T, 1.0, 1.001]), v)
    assert got.tolist() == [False, True, True]


def test_stuck_signal_needs_cycles_frozen_while_armed():
    s = StuckSignal(2, Q, T, arm_quanta=5, cycles=4)
    rate = np.array([0.01, 0.01])  # 30 quanta per cycle: armed
    x = np.array([1.0, 1.0])
    s.update(x, rate)
    for k in range(1, 4):
        x = np.array([1.0, 1.0 + 0.01 * T * k])  # strut 0 frozen, strut 1 moving
        assert not s.update(x, rate).any()
    assert s.update(np.array([1.0, 1.0 + 0.04 * T]), rate).tolist() == [True, False]
    assert s.max_run.tolist() == [4, 0]


def test_stuck_signal_is_not_armed_by_a_slow_strut():
    s = StuckSignal(1, Q, T, arm_quanta=5, cycles=2)
    slow = np.array([4 * Q / T])  # 4 quanta per cycle: below the arming rate of 5
    for _ in range(10):
        assert not s.update(np.array([1.0]), slow).any()
    assert s.max_run[0] == 0


def test_stuck_signal_run_resets_on_any_move():
    s = StuckSignal(1, Q, T, arm_quanta=1, cycles=3)
    rate = np.array([1.0])
    for x in (1.0, 1.0, 1.0, 1.000001, 1.000001, 1.000001):
        s.update(np.array([x]), rate)
    assert s.run[0] == 2 and not s.bad[0]


def test_debounce_counts_consecutive_trues():
    d = Debounce(2, 3)
    seq = [[1, 0], [1, 1], [0, 1], [1, 1], [1, 1], [1, 0]]
    out = [d.update(np.array(m, dtype=bool)).tolist() for m in seq]
    assert out[-2] == [False, True] and out[-1] == [True, False]
    assert not any(o[0] for o in out[:-1])


def _tracking(**kw):
    args = dict(n=2, period_s=T, tau_s=0.0015, delay_cycles=1, tol_n=25.0, tol_rel=0.1,
                cycles=3)
    args.update(kw)
    return ForceTracking(**args)


def test_force_tracking_follows_a_lagged_delayed_command():
    ft = _tracking()
    ft.reset(np.zeros(2))
    a = 1 - np.exp(-T / 0.0015)
    f_hat = 0.0
    cmds = [100.0] * 8
    for k, u in enumerate(cmds):
        # the drive: `u` was sent last cycle; with one cycle of transport it acts from the
        # update after this one, through the current loop's lag
        u_applied = cmds[k - 1] if k >= 1 else 0.0
        f_hat += a * (u_applied - f_hat)
        assert not ft.update(np.array([f_hat, f_hat]), np.array([u, u])).any()
        assert ft.predicted[0] == pytest.approx(f_hat)


def test_force_tracking_flags_a_strut_that_does_not_follow_after_cycles():
    ft = _tracking()
    ft.reset(np.zeros(2))
    out = []
    for _ in range(8):
        # strut 0 follows a 200 N command; strut 1 reads 0 N whatever it is told (jammed)
        out.append(ft.update(np.array([ft.predicted[0], 0.0]), np.array([200.0, 200.0])).copy())
    assert not any(o[0] for o in out)
    first = next(i for i, o in enumerate(out) if o[1])
    assert 3 <= first <= 5  # the prediction rises over the delay and lag, then 3 cycles


def test_force_tracking_tolerance_scales_with_the_force_and_settles_after_reset():
    ft = _tracking(cycles=1, settle_cycles=2)
    ft.reset(np.array([1000.0, 1000.0]))
    # 1000 N: limit 25 + 100 N; strut 0 is 110 N off (inside), strut 1 130 N (outside)
    assert not ft.update(np.array([1110.0, 1130.0]), np.full(2, 1000.0)).any()  # settling
    assert not ft.update(np.array([1110.0, 1130.0]), np.full(2, 1000.0)).any()
    assert ft.update(np.array([1110.0, 1130.0]), np.full(2, 1000.0)).tolist() == [False, True]


def test_updates_do_not_allocate():
    n = 6
    dets = [RangeCheck(np.zeros(n), np.ones(n)), RateCheck(np.ones(n), T),
            LengthRateConsistency(n, T, 1e-5), StuckSignal(n, Q, T, 5, 4), Debounce(n, 3),
            _tracking(n=n, settle_cycles=2)]
    x, v, m = np.full(n, 0.5), np.full(n, 0.01), np.ones(n, dtype=bool)
    calls = [lambda: dets[0].update(x), lambda: dets[1].update(x),
             lambda: dets[2].update(x, v), lambda: dets[3].update(x, v),
             lambda: dets[4].update(m), lambda: dets[5].update(x, v)]
    for c in calls:
        c()
    tracemalloc.start()
    try:
        def peak(c) -> int:  # the peak of traced memory above the baseline over 50 calls
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            for _ in range(50):
                c()
            return tracemalloc.get_traced_memory()[1] - base

        noop = peak(lambda: None)
        for c in calls:
            # one temporary (6,) array is ~160 B: the loop's own frames are the noop
            assert peak(c) - noop < 100, (c, peak(c), noop)
    finally:
        tracemalloc.stop()
