"""firmware/attitude.py: the IMU complementary filter and the body-attitude force feedback."""

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware.attitude import (
    AttitudeFeedback,
    AttitudeFilter,
    AttitudeParams,
    attitude_force_corrections,
    yaw_damping_forces,
)

G = 9.81
P = AttitudeParams(
    tau_s=0.5, roll_stiffness_n_per_rad=1000.0, roll_damping_n_s_per_rad=0.0,
    pitch_stiffness_n_per_rad=2000.0, pitch_damping_n_s_per_rad=0.0, max_correction_n=300.0,
    feedback_cutoff_hz=1000.0,
)


def _specific_force(roll: float, pitch: float) -> np.ndarray:
    """What a resting accelerometer in the body frame reads (R = Ry(pitch) Rx(roll))."""
    return G * np.array([-math.sin(pitch), math.cos(pitch) * math.sin(roll),
                         math.cos(pitch) * math.cos(roll)])


def test_filter_settles_on_the_accelerometer_tilt_despite_a_gyro_bias():
    f = AttitudeFilter(P)
    gyro = np.array([0.002, -0.002, 0.0])  # a 0.1 deg/s bias on roll and pitch rate
    for _ in range(3000):  # 9 s at 3 ms: many time constants
        f.update(gyro, _specific_force(0.05, -0.03), 0.003)
    # a bias b integrates to a steady offset of b·tau: 1 mrad here
    assert f.roll == pytest.approx(0.05, abs=1.5e-3)
    assert f.pitch == pytest.approx(-0.03, abs=1.5e-3)


def test_filter_follows_a_fast_rotation_through_the_gyro():
    f = AttitudeFilter(P)
    f.update(np.zeros(3), _specific_force(0.0, 0.0), 0.003)
    # 0.2 rad/s of roll for 0.3 s while the accelerometer (wrongly) still says level
    for _ in range(100):
        f.update(np.array([0.2, 0.0, 0.0]), _specific_force(0.0, 0.0), 0.003)
    assert 0.04 < f.roll < 0.06  # the gyro's 0.06 rad, pulled back a little by the accelerometer


def test_corrections_level_the_body():
    # left side up (roll > 0): the left legs (0, 1) push less, the right legs (2, 3) more
    d = attitude_force_corrections(P, 0.1, 0.0, 0.0, 0.0)
    assert d[0] < 0 and d[1] < 0 and d[2] > 0 and d[3] > 0
    # nose down (pitch > 0): the front legs (0, 2) push more, the hind legs (1, 3) less
    d = attitude_force_corrections(P, 0.0, 0.1, 0.0, 0.0)
    assert d[0] > 0 and d[2] > 0 and d[1] < 0 and d[3] < 0
    assert np.abs(attitude_force_corrections(P, 5.0, 5.0, 0.0, 0.0)).max() == 300.0


def test_axes_fixed_by_holding_legs_get_no_feedback():
    f = AttitudeFilter(P)
    f.update(np.zeros(3), _specific_force(0.1, 0.1), 0.003)
    left_tracking = AttitudeFeedback(P, holding=(2, 3))  # right legs hold: pitch is fixed
    assert left_tracking.roll_free and not left_tracking.pitch_free
    d = left_tracking.update(f, 0.003)
    assert d[0] == pytest.approx(-100.0, rel=1e-3)  # roll only: -k_roll * 0.1
    all_tracking = AttitudeFeedback(P, holding=())
    assert all_tracking.roll_free and all_tracking.pitch_free


def test_gyro_bias_learnt_at_rest_leaves_no_drift():
    bias = np.array([0.0017, -0.0017, 0.0])  # the plant's worst case, 0.1 deg/s
    level = _specific_force(0.0, 0.0)
    learnt, naive = AttitudeFilter(P), AttitudeFilter(P)
    for _ in range(100):  # 0.3 s standing still (STANDBY)
        learnt.update(bias, level, 0.003, at_rest=True)
        naive.update(bias, level, 0.003)
    assert learnt.gyro_bias == pytest.approx(bias)
    for _ in range(1000):  # 3 s controlled: the bias is no longer learnt, but still removed
        learnt.update(bias, level, 0.003)
        naive.update(bias, level, 0.003)
    assert abs(learnt.roll) < 1e-6 and abs(learnt.pitch) < 1e-6
    # without it the angle settles at bias * tau (here 0.85 mrad): the body would be held there
    assert naive.roll == pytest.approx(0.0017 * P.tau_s, rel=0.05)


def test_level_reference_is_the_attitude_at_activation():
    # an accelerometer bias makes the filter read 0.02 rad on a level body: no correction then
    f = AttitudeFilter(P)
    f.update(np.zeros(3), _specific_force(0.02, -0.01), 0.003)
    fb = AttitudeFeedback(P, holding=())
    fb.reset(f)
    assert np.abs(fb.update(f, 0.003)).max() < 1e-9
    # a real tilt from there is corrected as before: left side up 0.01 rad -> left legs -10 N
    for _ in range(2000):
        f.update(np.zeros(3), _specific_force(0.03, -0.01), 0.003)
    d = fb.update(f, 0.003)
    assert d[0] == pytest.approx(-10.0, rel=0.02) and d[2] == pytest.approx(10.0, rel=0.02)
    fb.reset()  # no filter: the reference is level
    assert fb.roll_ref == 0.0 and fb.pitch_ref == 0.0


YAW = AttitudeParams(tau_s=0.5, max_correction_n=300.0, yaw_lateral_n_s_per_rad=500.0,
                     yaw_longitudinal_n_s_per_rad=200.0, yaw_cutoff_hz=1000.0)
# leg positions (x, y) in R, m: front +x, left +y (LF, LH, RF, RH)
POS = np.array([[0.5, 0.45], [-0.5, 0.45], [0.5, -0.45], [-0.5, -0.45]])


def _body_yaw_moment(f_xy: np.ndarray) -> float:
    """Yaw moment (N m) on the body: the reaction -F of each plate force F, at the leg."""
    return float(np.sum(-POS[:, 0] * f_xy[:, 1] + POS[:, 1] * f_xy[:, 0]))


def test_yaw_damping_forces_oppose_the_yaw_rate():
    f = yaw_damping_forces(YAW, 0.1)
    # lateral: front legs push their plates +y, hind legs -y; longitudinal: left -x, right +x
    assert f[0, 1] == pytest.approx(50.0) and f[1, 1] == pytest.approx(-50.0)
    assert f[0, 0] == pytest.approx(-20.0) and f[2, 0] == pytest.approx(20.0)
    # the body gets -(4 a d_y + 4 b d_x) r, no net force
    assert _body_yaw_moment(f) == pytest.approx(-(4 * 0.5 * 500.0 + 4 * 0.45 * 200.0) * 0.1)
    assert f.sum(axis=0) == pytest.approx([0.0, 0.0])
    assert np.abs(yaw_damping_forces(YAW, 10.0)).max() == 300.0


def _yaw_filter(rate: float) -> AttitudeFilter:
    f = AttitudeFilter(YAW)
    for _ in range(3):
        f.update(np.array([0.0, 0.0, rate]), _specific_force(0.0, 0.0), 0.003)
    return f


def test_yaw_damping_is_applied_by_the_pose_holding_legs_only_when_some_leg_tracks():
    f = _yaw_filter(0.1)
    left = AttitudeFeedback(YAW, holding=(2, 3))
    left.update(f, 0.003)
    assert np.all(left.yaw_forces[:2] == 0.0) and left.yaw_forces[2, 1] == pytest.approx(50.0)
    every = AttitudeFeedback(YAW, holding=())  # all legs track force: all of them damp yaw
    every.update(f, 0.003)
    assert every.yaw_forces[1, 1] == pytest.approx(-50.0)
    passive = AttitudeFeedback(YAW, holding=(0, 1, 2, 3))  # the passive baseline: none
    passive.update(f, 0.003)
    assert np.all(passive.yaw_forces == 0.0)
    on_all = AttitudeFeedback(replace(YAW, yaw_legs="all"), holding=(2, 3))
    on_all.update(f, 0.003)
    assert on_all.yaw_forces[0, 1] == pytest.approx(50.0)
    left.reset(f)
    assert np.all(left.yaw_forces == 0.0)


def test_yaw_rate_has_the_gyro_bias_learnt_at_rest_removed():
    bias = np.array([0.0, 0.0, 0.0017])
    f = AttitudeFilter(YAW)
    for _ in range(100):
        f.update(bias, _specific_force(0.0, 0.0), 0.003, at_rest=True)
    f.update(bias + np.array([0.0, 0.0, 0.05]), _specific_force(0.0, 0.0), 0.003)
    assert f.yaw_rate == pytest.approx(0.05)


HEAVE = AttitudeParams(tau_s=0.5, max_correction_n=300.0, feedback_cutoff_hz=1000.0,
                       heave_stiffness_n_per_m=2500.0, heave_damping_n_s_per_m=600.0)


def test_heave_is_held_only_when_no_leg_holds_pose():
    # every leg tracking force: nothing else fixes the body's height, so the legs' mean plate Z
    # since activation (up = the body sinking onto the wheels) gets a common spring-damper
    f = _yaw_filter(0.0)
    z0 = np.full(4, -0.976)
    every = AttitudeFeedback(HEAVE, holding=())
    every.reset(f, z0)
    assert np.abs(every.update(f, 0.003, z0, np.zeros(4))).max() < 1e-9
    sunk = z0 + np.array([0.004, 0.002, 0.004, 0.002])  # mean 3 mm up
    d = every.update(f, 0.003, sunk, np.full(4, 0.01))
    assert d == pytest.approx(np.full(4, 2500.0 * 0.003 + 600.0 * 0.01))
    # a pose-holding leg fixes the height through its tyre: no heave term
    left = AttitudeFeedback(HEAVE, holding=(2, 3))
    left.reset(f, z0)
    assert np.all(left.update(f, 0.003, sunk, np.full(4, 0.01)) == 0.0)


UNLOAD = replace(P, unloaded_below_fraction=0.3, unloaded_hold_s=0.3, unloaded_blend_s=0.06)
DT = 0.003
FULL_PITCH = 2000.0 * 0.1  # k_pitch * 0.1 rad: the front legs push more, the hind legs less


def _pitched() -> AttitudeFilter:
    f = AttitudeFilter(UNLOAD)
    f.update(np.zeros(3), _specific_force(0.0, 0.1), DT)  # nose down 0.1 rad, level in roll
    return f


def _run(fb: AttitudeFeedback, f: AttitudeFilter, support, seconds: float) -> np.ndarray:
    d = None
    for _ in range(round(seconds / DT)):
        d = fb.update(f, DT, support=np.asarray(support, float))
    return d


def test_pitch_is_fed_back_while_a_pose_holding_wheel_is_unloaded():
    f = _pitched()
    fb = AttitudeFeedback(UNLOAD, holding=(2, 3))  # right legs hold: pitch fixed while loaded
    fb.reset(support=np.full(4, 600.0))
    loaded, rf_lifted = [600.0] * 4, [600.0, 600.0, 50.0, 600.0]
    assert np.all(_run(fb, f, loaded, 0.3) == 0.0)  # both right wheels loaded: no pitch term
    # the front-right wheel lifts (50 N < 0.3 x 600 N): blended in, not stepped
    first = fb.update(f, DT, support=np.asarray(rf_lifted))
    assert 0.0 < fb.pitch_weight <= DT / UNLOAD.unloaded_blend_s + 1e-12
    assert 0.0 < first[0] < 0.1 * FULL_PITCH
    d = _run(fb, f, rf_lifted, 0.1)  # past the blend: the whole pitch spring, as on a free axis
    assert fb.pitch_weight == 1.0
    assert d == pytest.approx(attitude_force_corrections(UNLOAD, 0.0, 0.1, 0.0, 0.0))
    assert d[0] == pytest.approx(FULL_PITCH) and d[1] == pytest.approx(-FULL_PITCH)
    # loaded again: held on for the hold time, then blended out
    _run(fb, f, loaded, 0.25)
    assert fb.pitch_weight == 1.0
    _run(fb, f, loaded, 0.05 + 0.06 + 0.01)
    assert fb.pitch_weight == 0.0
    assert np.abs(_run(fb, f, loaded, 0.01)).max() < 1e-9


def test_a_bouncing_wheel_does_not_chatter_the_feedback():
    f = _pitched()
    fb = AttitudeFeedback(UNLOAD, holding=(2, 3))
    fb.reset(support=np.full(4, 600.0))
    weights = []
    for _ in range(10):  # 0.1 s off, 0.1 s on the ground: each touchdown shorter than the hold
        _run(fb, f, [600.0, 600.0, 600.0, 0.0], 0.1)
        _run(fb, f, [600.0] * 4, 0.1)
        weights.append(fb.pitch_weight)
    assert min(weights) == 1.0


def test_an_unloaded_wheel_frees_only_the_axis_its_pair_holds():
    f = AttitudeFilter(UNLOAD)
    f.update(np.zeros(3), _specific_force(0.1, 0.1), DT)
    # hind legs hold (roll fixed, pitch free): an unloaded front wheel changes nothing ...
    hind = AttitudeFeedback(UNLOAD, holding=(1, 3))
    hind.reset(support=np.full(4, 600.0))
    before = _run(hind, f, [600.0] * 4, 0.1).copy()
    assert before == pytest.approx(attitude_force_corrections(UNLOAD, 0.0, 0.1, 0.0, 0.0))
    assert _run(hind, f, [0.0, 600.0, 0.0, 600.0], 0.1) == pytest.approx(before)
    # ... an unloaded hind-left wheel frees roll as well
    d = _run(hind, f, [600.0, 0.0, 600.0, 600.0], 0.1)
    assert d == pytest.approx(attitude_force_corrections(UNLOAD, 0.1, 0.1, 0.0, 0.0))


def test_no_release_without_its_threshold_or_the_support_forces():
    f = _pitched()
    off = AttitudeFeedback(replace(UNLOAD, unloaded_below_fraction=0.0), holding=(2, 3))
    off.reset(support=np.full(4, 600.0))
    assert np.all(_run(off, f, [600.0, 600.0, 0.0, 0.0], 0.2) == 0.0)
    blind = AttitudeFeedback(UNLOAD, holding=(2, 3))
    blind.reset(support=np.full(4, 600.0))
    for _ in range(50):
        d = blind.update(f, DT)
    assert np.all(d == 0.0)


def test_a_released_axis_gets_only_the_clamp_the_free_axes_leave():
    f = AttitudeFilter(UNLOAD)
    f.update(np.zeros(3), _specific_force(0.1, 0.1), DT)  # left side up, nose down
    tight = replace(UNLOAD, max_correction_n=150.0)
    fb = AttitudeFeedback(tight, holding=(2, 3))
    fb.reset(support=np.full(4, 600.0))
    d = _run(fb, f, [600.0, 600.0, 0.0, 600.0], 0.1)  # pitch released, roll always free
    # roll alone: -100 N on the left legs; the released pitch (+-200 N) fills the 50 N left
    assert d[0] == pytest.approx(-100.0 + 50.0) and d[1] == pytest.approx(-100.0 - 50.0)
    # on a robot whose pitch is always free the two share one clamp
    free = attitude_force_corrections(tight, 0.1, 0.1, 0.0, 0.0)
    assert free[0] == pytest.approx(100.0) and free[1] == pytest.approx(-150.0)


def _reference_filter_step(st: dict, gyro: np.ndarray, accel: np.ndarray, dt_s: float,
                           tau_s: float, gate: float) -> None:
    """The filter step in its array form (module doc), the reference of the scalar code."""
    from firmware.attitude import _gated

    w = gyro - st["bias"]
    roll_acc = math.atan2(accel[1], accel[2])
    pitch_acc = math.atan2(-accel[0], math.hypot(accel[1], accel[2]))
    sr, cr, tp = math.sin(st["roll"]), math.cos(st["roll"]), math.tan(st["pitch"])
    roll_dot = w[0] + (w[1] * sr + w[2] * cr) * tp
    pitch_dot = w[1] * cr - w[2] * sr
    k = dt_s / (tau_s + dt_s)
    roll_g, pitch_g = st["roll"] + roll_dot * dt_s, st["pitch"] + pitch_dot * dt_s
    st["roll"] = roll_g + k * _gated(roll_acc - roll_g, gate)
    st["pitch"] = pitch_g + k * _gated(pitch_acc - pitch_g, gate)
    st["rates"] = (roll_dot, pitch_dot, w[2])


def test_filter_step_is_bit_identical_to_its_array_form():
    rng = np.random.default_rng(7)
    p = replace(P, accel_gate_rad=0.05)
    f = AttitudeFilter(p)
    bias = np.array([0.01, -0.02, 0.005])
    f.update(bias, _specific_force(0.1, -0.05), 0.001, at_rest=True)  # learns the bias
    st = {"bias": f.gyro_bias.copy(), "roll": f.roll, "pitch": f.pitch}
    for n in range(500):
        gyro = rng.normal(0.0, 0.5, 3)
        accel = _specific_force(*rng.normal(0.0, 0.2, 2)) + rng.normal(0.0, 2.0, 3)
        if n == 250:  # edge cases: a large innovation, an exactly level reading
            accel = np.array([0.0, 0.0, G])
        f.update(gyro, accel, 0.001)
        _reference_filter_step(st, gyro, accel, 0.001, p.tau_s, p.accel_gate_rad)
        assert (f.roll, f.pitch) == (st["roll"], st["pitch"])
        assert (f.roll_rate, f.pitch_rate, f.yaw_rate) == st["rates"]


def test_feedback_update_is_bit_identical_to_its_array_form():
    # every leg tracks force (all axes free, yaw on every leg): `update` low-passes exactly
    # `attitude_force_corrections` and `yaw_damping_forces`
    rng = np.random.default_rng(3)
    p = replace(YAW, roll_stiffness_n_per_rad=1000.0, pitch_stiffness_n_per_rad=2000.0,
                roll_damping_n_s_per_rad=200.0, pitch_damping_n_s_per_rad=300.0,
                feedback_cutoff_hz=3.0, yaw_cutoff_hz=15.0)
    fb = AttitudeFeedback(p, holding=())
    dt = 0.001
    a = 1.0 - math.exp(-2.0 * math.pi * p.feedback_cutoff_hz * dt)
    a_y = 1.0 - math.exp(-2.0 * math.pi * p.yaw_cutoff_hz * dt)
    c, yf = np.zeros(4), np.zeros((4, 2))
    att = AttitudeFilter(p)
    for n in range(400):
        scale = 5.0 if n % 50 == 0 else 0.1  # now and then beyond the clamp
        att.roll, att.pitch, att.roll_rate, att.pitch_rate, att.yaw_rate = rng.normal(
            0.0, scale, 5)
        fb.update(att, dt)
        c = c + a * (attitude_force_corrections(p, att.roll, att.pitch, att.roll_rate,
                                                att.pitch_rate) - c)
        yf = yf + a_y * (yaw_damping_forces(p, att.yaw_rate) - yf)
        assert fb.corrections.tobytes() == c.tobytes()
        assert fb.yaw_forces.tobytes() == yf.tobytes()
