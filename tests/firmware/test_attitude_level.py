"""firmware/attitude.py: the pose-holding legs level the axis they hold (Z reference offsets)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware.attitude import AttitudeFeedback, AttitudeFilter, AttitudeParams, level_z_offsets

G = 9.81
DT = 0.003
LEVEL = AttitudeParams(
    tau_s=4.0, max_correction_n=300.0, feedback_cutoff_hz=1000.0,
    level_stiffness_m_per_rad=0.5, level_damping_m_s_per_rad=0.1, level_cutoff_hz=1000.0,
    max_level_m=0.01, unloaded_below_fraction=0.1, unloaded_hold_s=0.3, unloaded_blend_s=0.06,
)
RIGHT = (2, 3)  # `--legs left`: RF and RH hold pose, so they hold pitch


def _level_filter(gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> AttitudeFilter:
    """A filter started level, then one step with the gyro reading `gyro` (rad/s)."""
    f = AttitudeFilter(LEVEL)
    f.update(np.zeros(3), np.array([0.0, 0.0, G]), DT)
    f.update(np.asarray(gyro, float), np.array([0.0, 0.0, G]), DT)
    return f


def _feedback(holding=RIGHT, p: AttitudeParams = LEVEL) -> AttitudeFeedback:
    fb = AttitudeFeedback(p, holding=holding)
    fb.reset(_level_filter(), support=np.full(4, 600.0))
    return fb


def test_nose_up_lowers_the_front_and_raises_the_hind_pose_holding_leg():
    # the drive ramp squats the hind tyre: nose up (pitch < 0, pitch rate < 0); to level, the
    # front-right leg shortens (its plate up in A, + Z) and the hind-right one lengthens
    f = _level_filter((0.0, -0.02, 0.0))
    fb = _feedback()
    fb.update(f, DT, support=np.full(4, 600.0))
    z = fb.z_level
    assert z[2] > 0.0 and z[3] < 0.0
    assert z[0] == 0.0 and z[1] == 0.0  # the force-tracking legs' Z belongs to their force law
    want = level_z_offsets(LEVEL, f.roll, f.pitch, f.roll_rate, f.pitch_rate,
                           pitch_legs=np.array([0.0, 0.0, 1.0, 1.0]))
    assert z == pytest.approx(want, rel=1e-7)  # one step of the 1 kHz low-pass: 6.5e-9 short
    assert z[2] == pytest.approx(0.1 * 0.02 - 0.5 * f.pitch, rel=1e-7)


def test_the_offsets_are_low_passed_and_clamped():
    slow = replace(LEVEL, level_cutoff_hz=2.0)
    f = _level_filter((0.0, -0.02, 0.0))
    fb = _feedback(p=slow)
    fb.update(f, DT, support=np.full(4, 600.0))
    alpha = 1.0 - math.exp(-2.0 * math.pi * 2.0 * DT)
    assert fb.z_level[2] == pytest.approx(alpha * (0.1 * 0.02 - 0.5 * f.pitch), rel=1e-9)
    hard = _level_filter((0.0, -5.0, 0.0))  # 0.5 m of damping term: held at the clamp
    fb = _feedback()
    fb.update(hard, DT, support=np.full(4, 600.0))
    assert fb.z_level[2] == pytest.approx(0.01) and fb.z_level[3] == pytest.approx(-0.01)
    raw = level_z_offsets(LEVEL, 0.0, 0.0, 0.0, -5.0, pitch_legs=np.ones(4))
    assert np.abs(raw).max() == pytest.approx(0.01)


def test_a_pair_holding_roll_levels_roll():
    # hind legs hold (roll fixed through them): left side up (roll > 0) -> the hind-left leg
    # shortens, the hind-right one lengthens; the front legs track force and get nothing
    f = _level_filter((0.03, 0.0, 0.0))
    fb = _feedback(holding=(1, 3))
    fb.update(f, DT, support=np.full(4, 600.0))
    z = fb.z_level
    assert z[1] > 0.0 and z[3] < 0.0 and z[0] == 0.0 and z[2] == 0.0
    want = level_z_offsets(LEVEL, f.roll, f.pitch, f.roll_rate, f.pitch_rate,
                           roll_legs=np.array([0.0, 1.0, 0.0, 1.0]))
    assert z == pytest.approx(want, rel=1e-7)  # one step of the 1 kHz low-pass: 6.5e-9 short


def test_no_levelling_on_the_passive_robot_or_without_pose_holding_legs():
    f = _level_filter((0.03, -0.02, 0.0))
    for holding in ((0, 1, 2, 3), ()):
        fb = _feedback(holding=holding)
        assert not fb.levels
        fb.update(f, DT, support=np.full(4, 600.0))
        assert np.all(fb.z_level == 0.0)


def test_no_levelling_without_its_gains():
    fb = _feedback(p=replace(LEVEL, level_stiffness_m_per_rad=0.0, level_damping_m_s_per_rad=0.0))
    assert not fb.levels
    fb.update(_level_filter((0.0, -0.02, 0.0)), DT, support=np.full(4, 600.0))
    assert np.all(fb.z_level == 0.0)


def test_a_released_axis_is_not_levelled_by_its_pair():
    # the front-right wheel lifts: its pair holds pitch no more (the force-tracking legs get the
    # pitch feedback instead), so the pair's levelling is blended out with the same weight
    f = _level_filter((0.0, -0.02, 0.0))
    fb = _feedback()
    for _ in range(round(0.1 / DT)):
        fb.update(f, DT, support=np.array([600.0, 600.0, 0.0, 600.0]))
    assert fb.pitch_weight == 1.0
    assert np.abs(fb.z_level).max() < 1e-12


def test_reset_clears_the_offsets():
    fb = _feedback()
    fb.update(_level_filter((0.0, -0.02, 0.0)), DT, support=np.full(4, 600.0))
    assert fb.z_level[2] != 0.0
    fb.reset(_level_filter(), support=np.full(4, 600.0))
    assert np.all(fb.z_level == 0.0)
