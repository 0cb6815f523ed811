"""The single-leg rig scenarios end to end (tools/scenarios/leg.py): the paper's figures as floors.

Each run goes through the whole chain (plant with friction, lag, sensor noise; CAN; firmware) and
the metrics come from the plant's ground truth. Thresholds: paper Sec. 4, Sec. 5.1, Table 3.
"""

from __future__ import annotations

import numpy as np
import pytest

from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.series import load_series

CONTROL = "/fw/leg0/control"
TABLE3_MPC = {1.0: (0.0015, 0.0008), 2.0: (0.001, 0.0004), 4.0: (0.006, 0.0061)}  # delay s, amp rad


def _run(tmp_path, scenario, controller="mpc", duration=None, name="x", options=(), seed=1):
    req = RunRequest(
        scenario=scenario, controller=controller, duration_s=duration, seed=seed,
        out=tmp_path / f"{name}.mcap", overrides=tuple(options),
    )
    res = run_scenario(req)
    return res.metrics, res.log_path


def _attitude(tmp_path, controller, freq, duration, settle):
    opts = (f"scenario.frequency_hz={freq}", f"scenario.settle_s={settle}")
    return _run(tmp_path, "leg-attitude", controller, duration, f"att-{controller}-{freq}", opts)[0]


def test_leg_attitude_2hz_meets_table3(tmp_path):
    m = _attitude(tmp_path, "mpc", 2.0, 1.5, 0.5)  # two whole periods after 0.5 s
    delay, amp = TABLE3_MPC[2.0]
    assert abs(m["amplitude_error"]) <= amp, m
    assert abs(m["delay_s"]) <= delay, m
    assert m["qp_solved_pct"] >= 99.9


@pytest.mark.slow
@pytest.mark.parametrize("freq", [1.0, 4.0])
def test_leg_attitude_1_and_4hz_meet_table3(tmp_path, freq):
    m = _attitude(tmp_path, "mpc", freq, 2.0 if freq == 4.0 else 2.5, 0.5)
    delay, amp = TABLE3_MPC[freq]
    assert abs(m["amplitude_error"]) <= amp, m
    assert abs(m["delay_s"]) <= delay, m
    assert m["qp_solved_pct"] >= 99.9


@pytest.mark.slow
def test_mpc_beats_pi_on_leg_attitude(tmp_path):
    mpc = _attitude(tmp_path, "mpc", 2.0, 1.5, 0.5)
    pi = _attitude(tmp_path, "pi", 2.0, 1.5, 0.5)
    assert abs(mpc["amplitude_error"]) < abs(pi["amplitude_error"]), (mpc, pi)
    assert abs(mpc["delay_s"]) < abs(pi["delay_s"]), (mpc, pi)


def test_leg_step_meets_table2_and_the_force_limit(tmp_path):
    m, _ = _run(tmp_path, "leg-step", duration=0.3, name="step")
    assert abs(m["steady_state_error_pct"]) < 1.7, m
    assert m["overshoot_pct"] < 2.0, m
    # the 10-90 % rise can be no faster than ±700 N allow, and should be close to it
    assert 1.0 <= m["rise_time_ratio"] <= 2.0, m
    assert m["qp_solved_pct"] >= 99.9


@pytest.mark.slow
def test_leg_sine_meets_the_paper(tmp_path):
    m, _ = _run(tmp_path, "leg-sine", duration=1.0, name="sine", options=("scenario.settle_s=0.3",))
    assert abs(m["amplitude_error"]) <= 0.0004, m
    assert abs(m["delay_s"]) <= 0.0005, m


@pytest.mark.slow
def test_leg_bezier_mpc_under_paper_error_and_beats_pi(tmp_path):
    mpc, _ = _run(tmp_path, "leg-bezier", "mpc", name="bz-mpc")
    assert mpc["max_error_mm"] < 0.3, mpc
    assert mpc["qp_solved_pct"] >= 99.9
    pi, _ = _run(tmp_path, "leg-bezier", "pi", name="bz-pi")
    # a fair baseline: the PI with its inverse-dynamics feed-forward (measured 3.9 mm; the
    # paper's PI 2.7 mm; without the feed-forward 44 mm, docs/tuning.md)
    assert pi["max_error_mm"] < 5.0, pi
    assert mpc["max_error_mm"] < pi["max_error_mm"], (mpc, pi)
    assert mpc["rms_error_mm"] < pi["rms_error_mm"], (mpc, pi)


def test_same_seed_gives_identical_commands_and_other_seed_does_not(tmp_path):
    runs = [_run(tmp_path, "leg-attitude", duration=0.15, name=f"d{i}", seed=s)[1]
            for i, s in enumerate((3, 3, 4))]
    cmds = [load_series(p, [CONTROL]).field(CONTROL, "command") for p in runs]
    assert cmds[0].shape[0] > 20
    np.testing.assert_array_equal(cmds[0], cmds[1])
    assert not np.array_equal(cmds[0], cmds[2])  # the noise really is seeded
