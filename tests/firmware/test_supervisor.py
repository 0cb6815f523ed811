"""firmware/supervisor.py: the whole-robot rules on synthetic inputs, their parameters' validation,
and the rules as the firmware applies them on the lockstep robot (tests/firmware/rig.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware.modes import Mode
from firmware.params import load_params
from firmware.supervisor import DEGRADE, FAULT, NONE, RobotChecks
from hal.errors import ConfigError
from tests.firmware.rig import Rig

T = 0.003
U_MAX = 700.0
SUPPORT = np.full(4, 500.0)
CALM = np.zeros((4, 6))


def _params(**kw):
    return replace(load_params().supervision, **kw)


def _checks(**kw) -> RobotChecks:
    return RobotChecks(_params(**kw), 4, T, U_MAX)


@pytest.mark.parametrize("limit_deg", [10.0, 25.0])
def test_tilt_beyond_the_limit_faults(limit_deg):
    rc = _checks(tilt_limit_rad=math.radians(limit_deg))
    below = math.radians(limit_deg - 0.1)
    assert rc.update(below, -below, 0.0, 0.0, SUPPORT, CALM) == NONE
    assert rc.update(0.0, -math.radians(limit_deg + 0.1), 0.0, 0.0, SUPPORT, CALM) == FAULT
    assert rc.reason.startswith("tilt")


@pytest.mark.parametrize("loss_s", [0.03, 0.09])
def test_a_wheel_unloaded_longer_than_support_loss_s_faults(loss_s):
    rc = _checks(support_min_n=20.0, support_loss_s=loss_s)
    n = math.ceil(loss_s / T - 1e-9)
    support = SUPPORT.copy()
    support[2] = 5.0
    for _ in range(n - 1):
        assert rc.update(0.0, 0.0, 0.0, 0.0, support, CALM) == NONE
    assert rc.update(0.0, 0.0, 0.0, 0.0, support, CALM) == FAULT
    assert rc.reason.startswith("support lost: leg2")


def test_a_pose_holding_leg_may_lift_its_wheel():
    rc = RobotChecks(_params(support_min_n=20.0, support_loss_s=0.03), 4, T, U_MAX,
                     support_legs=(0, 1))
    low = SUPPORT.copy()
    low[2:] = -50.0  # both right wheels in the air (pose-holding legs)
    assert all(rc.update(0.0, 0.0, 0.0, 0.0, low, CALM) == NONE for _ in range(100))
    low[1] = 0.0
    assert max(rc.update(0.0, 0.0, 0.0, 0.0, low, CALM) for _ in range(10)) == FAULT


def test_a_wheel_that_touches_down_again_starts_its_count_over():
    rc = _checks(support_min_n=20.0, support_loss_s=0.03)  # 10 cycles
    low = SUPPORT.copy()
    low[0] = 0.0
    for _ in range(5):
        for _ in range(9):
            assert rc.update(0.0, 0.0, 0.0, 0.0, low, CALM) == NONE
        assert rc.update(0.0, 0.0, 0.0, 0.0, SUPPORT, CALM) == NONE


@pytest.mark.parametrize("sat_s", [0.03, 0.3])
def test_sustained_saturation_degrades(sat_s):
    rc = _checks(saturation_fraction=0.98, saturation_s=sat_s)
    n = math.ceil(sat_s / T - 1e-9)
    cmd = CALM.copy()
    cmd[3, 4] = -0.99 * U_MAX
    for _ in range(n - 1):
        assert rc.update(0.0, 0.0, 0.0, 0.0, SUPPORT, cmd) == NONE
    assert rc.update(0.0, 0.0, 0.0, 0.0, SUPPORT, cmd) == DEGRADE
    assert rc.reason.startswith("struts saturated: leg3")


def test_a_command_below_the_saturation_fraction_is_not_saturated():
    rc = _checks(saturation_fraction=0.98, saturation_s=0.03)
    cmd = CALM.copy()
    cmd[0, 0] = 0.97 * U_MAX
    assert all(rc.update(0.0, 0.0, 0.0, 0.0, SUPPORT, cmd) == NONE for _ in range(100))


def test_a_braked_leg_is_judged_neither_for_support_nor_for_its_unsent_commands():
    # a rigid mission brakes a leg's struts: its wheel may lift, its computed command is never sent
    rc = RobotChecks(_params(support_min_n=20.0, support_loss_s=0.03, saturation_s=0.03), 4, T,
                     U_MAX, support_legs=(0, 1, 2, 3), braked_legs=(2,))
    low, cmd = SUPPORT.copy(), CALM.copy()
    low[2], cmd[2, 0] = -50.0, U_MAX
    assert all(rc.update(0.0, 0.0, 0.0, 0.0, low, cmd) == NONE for _ in range(100))
    low[1] = 0.0  # a commanded leg still is
    assert max(rc.update(0.0, 0.0, 0.0, 0.0, low, CALM) for _ in range(20)) == FAULT


def test_force_tracking_does_not_judge_a_braked_leg():
    from firmware.supervisor import SensorChecks

    p = load_params()
    lag = p.controllers.control.actuator_lag_s
    checks = SensorChecks(p.supervision, 2, T, 1e-6, 0.05, lag, braked_legs=(1,))
    lengths, still = np.full(6, 0.9), np.zeros(6)
    valid = np.ones(6, dtype=bool)
    commanded = np.full(6, 100.0)
    noise = np.random.default_rng(1)

    def cycle(force_leg0, force_leg1):
        # the load cells' noise: a live cell never repeats (the frozen-cell rule stays quiet)
        checks.load(0, lengths, still, force_leg0 + noise.normal(0, 2, 6), valid, commanded)
        checks.load(1, lengths, still, force_leg1 + noise.normal(0, 2, 6), valid, commanded)
        return checks.update()

    cycle(np.full(6, 100.0), np.full(6, 100.0))
    checks.activate()
    n = 2 * p.supervision.force_cycles + round(p.supervision.force_settle_s / T)
    assert not any(cycle(np.full(6, 100.0), np.full(6, -400.0)) for _ in range(n))
    assert any(cycle(np.full(6, -400.0), np.full(6, -400.0)) for _ in range(n))
    assert checks.fault.startswith("leg0 strut 1: force does not follow")


def test_the_stuck_encoder_rule_judges_only_struts_commanded_force():
    from firmware.supervisor import SensorChecks

    p = load_params()
    q = 1e-6  # the length quantum (m)
    checks = SensorChecks(p.supervision, 2, T, q, 0.05, p.controllers.control.actuator_lag_s,
                          braked_legs=(1,))
    lengths, valid = np.full(6, 0.9), np.ones(6, dtype=bool)
    # a braked strut's velocity signal shows the brake's vibration; its count stands still
    shaking = np.full(6, 3.0 * p.supervision.stuck_arm_quanta * q / T)
    noise = np.random.default_rng(2)

    def cycle(v_leg0):
        for i, v in ((0, v_leg0), (1, shaking)):
            checks.load(i, lengths, v, 100.0 + noise.normal(0, 2, 6), valid, np.full(6, 100.0))
        return checks.update()

    n = 3 * p.supervision.stuck_cycles
    # STANDBY: every strut braked, none judged
    assert not any(cycle(shaking) for _ in range(n))
    checks.activate()
    # ACTIVE: the braked leg 1 still not; leg 0, commanded FORCE, is
    assert not any(cycle(np.zeros(6)) for _ in range(n))
    assert any(cycle(shaking) for _ in range(n))
    assert checks.fault == "leg0 strut 1: encoder stuck"
    checks.stop_forcing()  # braked again: not judged
    assert not any(cycle(shaking) for _ in range(n))


def _sine(rc: RobotChecks, f_hz: float, amp: float, seconds: float, axis: int = 0) -> int:
    worst = NONE
    for k in range(round(seconds / T)):
        g = amp * math.sin(2 * math.pi * f_hz * k * T)
        worst = max(worst, rc.update(0.0, 0.0, g if axis == 0 else 0.0, g if axis else 0.0,
                                     SUPPORT, CALM))
    return worst


@pytest.mark.parametrize("limit", [0.05, 0.2])
def test_a_roll_rate_oscillation_in_the_band_degrades(limit):
    # a 38 Hz roll limit cycle of RMS 1.5 x the limit (amplitude x sqrt 2)
    rc = _checks(oscillation_limit_radps=limit)
    assert _sine(rc, 38.0, 1.5 * limit * math.sqrt(2), 1.0) == DEGRADE
    assert rc.reason.startswith("oscillation")
    rc = _checks(oscillation_limit_radps=limit)
    assert _sine(rc, 38.0, 0.7 * limit * math.sqrt(2), 2.0, axis=1) == NONE
    assert rc.max_oscillation_radps == pytest.approx(0.7 * limit, rel=0.15)


def test_slow_body_motion_and_a_gyro_bias_are_not_oscillation():
    rc = _checks(oscillation_limit_radps=0.05)
    assert _sine(rc, 1.0, 0.5, 3.0) == NONE  # 0.5 rad/s at 1 Hz: driving over a bump
    for _ in range(500):
        assert rc.update(0.0, 0.0, 0.3, -0.3, SUPPORT, CALM) == NONE  # a constant rate


@pytest.mark.parametrize("bad", ["supervision.oscillation_band_hz=[60.0, 20.0]",
                                 "supervision.oscillation_band_hz=[20.0]",
                                 "supervision.tilt_limit_deg=95",
                                 "supervision.stuck_cycles=0",
                                 "supervision.force_tol_n=-1",
                                 "supervision.loadcell_frozen_cycles=1",
                                 "supervision.unknown=1"])
def test_bad_supervision_parameters_are_refused_at_load(bad):
    with pytest.raises(ConfigError, match="supervision"):
        load_params(None, [bad])


def test_an_oscillation_band_beyond_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        RobotChecks(_params(oscillation_band_hz=(20.0, 200.0)), 4, T, U_MAX)


# -- on the lockstep robot: the reaction and its reason on /fw/mode ------------------------------
# every rule but the one under test lifted (this rig's robot runs its struts at the limit within
# 0.1 s of activation on Hold(): tests/firmware/test_app.py)
QUIET = {"supervision.force_tol_n": "1e6", "supervision.consistency_tol_m": "1.0",
         "supervision.saturation_s": "100.0", "supervision.oscillation_limit_radps": "1e3",
         "supervision.tilt_limit_deg": "90", "supervision.support_min_n": "0"}


def _robot(**rule: str) -> tuple[Rig, list]:
    over = {**QUIET, **{f"supervision.{k}": v for k, v in rule.items()}}
    rig = Rig(robot=True, overrides=tuple(f"{k}={v}" for k, v in over.items()))
    seen: list = []
    rig.fw.on_transition(seen.append)
    return rig, seen


def test_tilt_on_the_robot_faults_then_safe():
    rig, seen = _robot(tilt_limit_deg="0.001")
    try:
        rig.run(15)
        assert seen[-1].mode is Mode.SAFE and seen[-2].mode is Mode.FAULT
        assert seen[-2].previous is Mode.ACTIVE and seen[-2].reason.startswith("tilt")
        assert rig.fw.safe_state_reached
    finally:
        rig.close()


def test_oscillation_on_the_robot_brakes_the_struts_and_stays_braked():
    rig, seen = _robot(oscillation_limit_radps="1e-6")
    try:
        rig.run(40)
        modes = [t.mode for t in seen]
        assert modes == [Mode.WAIT_SENSORS, Mode.STANDBY, Mode.ACTIVE, Mode.STANDBY]
        assert seen[-1].reason.startswith("oscillation")
        assert rig.fw.mode is Mode.STANDBY  # latched: the enable time is past, no re-enable
    finally:
        rig.close()
