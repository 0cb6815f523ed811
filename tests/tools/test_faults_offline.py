"""The supervision detectors on what the firmware read: false-alarm margin on fault-free runs of
every scenario, detection time on a stuck encoder and a length jump (tools/faults/offline.py)."""

from __future__ import annotations

import pytest

from tools.faults.offline import DetectorConfig, detector_run
from tools.lockstep_runner import RunRequest, run_scenario

CFG = DetectorConfig.from_firmware()
SCENARIOS = {"leg-step": 0.3, "leg-sine": 1.0, "leg-attitude": 1.0, "leg-bezier": 1.5,
             "speed-bumps": 1.5}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_no_false_alarm_with_margin(scenario, tmp_path):
    log = run_scenario(RunRequest(scenario=scenario, duration_s=SCENARIOS[scenario],
                                  out=tmp_path / "x.mcap")).log_path
    r = detector_run(log, CFG)
    assert r.first_stuck_tick < 0 and r.first_inconsistent_tick < 0, r
    assert max(r.stuck_max_run.values()) <= CFG.cycles - 2, r  # two cycles of margin
    assert max(r.residual_max_m.values()) <= 0.5 * CFG.tol_m, r  # a factor 2 of margin
    assert r.first_force_tick < 0, r
    assert max(r.force_max_run.values()) <= CFG.force_cycles - 3, r  # three cycles of margin


@pytest.mark.slow
@pytest.mark.parametrize("spec, within", [
    ("stuck:leg0.3.strut_length@0.5s", 40),  # armed only while the strut moves 2 quanta per cycle
    ("rate:leg0.3.strut_length@0.5s,step=0.02", 1),
])
def test_a_frozen_or_jumping_length_is_detected(spec, within, tmp_path):
    log = run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.6, out=tmp_path / "f.mcap",
                                  faults=(spec,))).log_path
    r = detector_run(log, CFG, onset_ns=500_000_000)
    first = min(t for t in (r.first_stuck_tick, r.first_inconsistent_tick) if t >= 0)
    assert 0 <= first - 167 <= within, r  # onset tick: ceil(0.5 s / 3 ms) = 167


@pytest.mark.slow
@pytest.mark.parametrize("spec, lag", [  # cycles until the force error builds, beyond the count
    ("strut_jam:leg0.3@0.5s", 75),
    ("drive_brake:leg0.3@0.5s", 75),
    ("drive_ignore:leg0.3@0.5s", 35),
    ("loadcell_bias:leg0.3@0.5s,bias_n=200", 3),
])
def test_a_drive_not_following_its_command_is_detected(spec, lag, tmp_path):
    within = CFG.force_cycles + lag
    log = run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.8, out=tmp_path / "f.mcap",
                                  faults=(spec,))).log_path
    r = detector_run(log, CFG, onset_ns=500_000_000)
    assert 0 <= r.first_force_tick - 167 <= within, r


FRICTIONLESS = ("plant.actuator.static_friction_coeff=0", "plant.actuator.dynamic_friction_coeff=0",
                "plant.actuator.friction_floor_n=0")
# the robot's plate twist weights before the roll / pitch rates weighed 40 (tools/scenarios/
# scenarios.toml): on frictionless cylinders they let the collective roll mode cycle in the
# monitor's band (with today's weights the loop runs into a faster cycle that a sensor rule stops)
EARLIER_TWIST_WEIGHTS = ("mpc.qv_diag=[100.0, 0.0, 100.0, 10.0, 10.0, 10.0]",)


@pytest.mark.slow
def test_the_oscillation_monitor_degrades_on_a_real_body_oscillation_only(tmp_path):
    # speed-bumps, constant impedance, left legs tracking, on frictionless cylinders (outside
    # the envelope: the drives' friction damps the plates' collective roll mode, docs/margins.md)
    # with the earlier twist weights:
    # the body falls into a ~39 Hz roll cycle within half a second and the monitor brakes the
    # struts. Real, not an IMU artefact: the true body rates through the monitor's own filter
    # reach the threshold when it fires. The same run with the nominal cylinders stays ACTIVE,
    # far below it.
    from tools.faults.offline import oscillation_track

    opts = ('impedance="constant"', 'legs="left"')
    res = run_scenario(RunRequest(scenario="speed-bumps", out=tmp_path / "c.mcap", duration_s=3.0,
                                  overrides=FRICTIONLESS + EARLIER_TWIST_WEIGHTS,
                                  extra_scenario_options=opts))
    assert res.final_reason.startswith("oscillation"), res.final_reason
    o = oscillation_track(res.log_path)
    assert o.t_s[-1] < 2.0  # degraded then (ACTIVE ends)
    assert o.truth_radps[-1] >= 0.9 * o.limit  # the body itself, in the band, at the limit
    assert abs(o.imu_radps[-1] - o.truth_radps[-1]) < 0.1 * o.limit  # the IMU saw what it did
    nominal = run_scenario(RunRequest(scenario="speed-bumps", out=tmp_path / "n.mcap",
                                      duration_s=3.0, extra_scenario_options=opts))
    assert nominal.final_mode == "ACTIVE", nominal.final_reason
    q = oscillation_track(nominal.log_path)
    assert q.truth_radps.max() < 0.25 * q.limit and q.imu_radps.max() < 0.25 * q.limit
