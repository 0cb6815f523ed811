"""The supervisor's rules as the firmware applies them (firmware/app.py + firmware/supervisor.py),
on fake buses (app_harness.py): one test per rule, each checked against the parameter it names
where it has one (so a hard-coded count fails too), and the reason that reaches /fw/mode.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from firmware.modes import Mode
from hal.error_frames import error_frame
from tests.firmware.app_harness import PROTOCOL, Harness

BRAKE, FORCE = 0, 1
NMT_STOPPED = 4


def _reasons(h: Harness) -> list[str]:
    out: list[str] = []
    h.fw.on_transition(lambda t: out.append(t.reason))
    return out


def _emcy(h: Harness, strut: int, code: int = 0x2310) -> None:
    c = PROTOCOL.node_message(PROTOCOL.cylinders[strut], "EMCY")
    h.bus.rx.append(can.Message(arbitration_id=c.frame_id, data=bytes(c.encode((code, 1, 0))),
                                is_extended_id=False, timestamp=h.k * 3e-3))


# -- the HAL's health ---------------------------------------------------------------------------
def test_a_drive_reporting_nmt_stopped_in_active_faults_naming_it():
    h = Harness()
    reasons = _reasons(h)
    h.run_until_active()
    h.leg.nmt_state = NMT_STOPPED  # heartbeats keep coming, PDOs too: only the NMT state says it
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT and (modes == BRAKE).all()
    assert "NMT" in reasons[-1] and "node 1" in reasons[-1]


def test_a_drive_emcy_in_active_faults_naming_the_code():
    h = Harness()
    reasons = _reasons(h)
    h.run_until_active()
    h.tick()
    _emcy(h, 2)
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT and (modes == BRAKE).all()
    assert "EMCY 0x2310" in reasons[-1] and "node 3" in reasons[-1]


def test_bus_off_reported_by_an_error_frame_faults():
    h = Harness()
    reasons = _reasons(h)
    h.run_until_active()
    h.bus.rx.append(error_frame(can.BusState.ERROR, h.k * 3e-3, "fake"))
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT and (modes == BRAKE).all()
    assert "bus-off" in reasons[-1]


def test_a_node_lost_in_standby_faults_and_never_gets_force():
    h = Harness(enable_at_ns=30 * 3_000_000)
    reasons = _reasons(h)
    for _ in range(10):
        h.tick()
    assert h.fw.mode is Mode.STANDBY
    for _ in range(30):
        h.leg.skip.add(4)
        modes, _f = h.tick()
        assert (modes == BRAKE).all()
    assert h.fw.mode is Mode.SAFE
    assert any(r.startswith("node timeout") and "node 5" in r for r in reasons)


def test_standby_needs_every_node_operational():
    h = Harness(["supervisor.wait_sensors_timeout_s=0.03"], enable_at_ns=0)
    h.leg.nmt_state = NMT_STOPPED  # PDOs valid, heartbeats say stopped
    seen: list = []
    h.fw.on_transition(seen.append)
    for _ in range(15):
        modes, _f = h.tick()
        assert (modes == BRAKE).all()
    assert [t.mode for t in seen] == [Mode.WAIT_SENSORS, Mode.FAULT, Mode.SAFE]
    assert "NMT" in seen[1].reason


# -- plausibility of the readings ---------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 6])
def test_a_stuck_encoder_faults_after_stuck_cycles(n):
    h = Harness([f"supervision.stuck_cycles={n}", "supervision.consistency_tol_m=1.0"])
    reasons = _reasons(h)
    h.run_until_active()
    h.leg.velocities[3] = 0.01  # the drive says the strut moves 30 µm per cycle; its count does not
    for _ in range(n - 1):
        h.tick()
        assert h.fw.mode is Mode.ACTIVE
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT and (modes == BRAKE).all()
    assert reasons[-1] == "leg0 strut 4: encoder stuck"


@pytest.mark.parametrize("n", [2, 4])
def test_inconsistent_length_and_velocity_repeat_the_command_then_fault(n):
    h = Harness([f"supervision.consistency_cycles={n}", "supervision.stuck_arm_quanta=1e9"])
    reasons = _reasons(h)
    h.run_until_active()
    _m, before = h.tick()
    for k in range(n):
        h.leg.lengths[1] += 0.001  # 1 mm per cycle with the velocity signal at 0
        modes, f = h.tick()
        if k < n - 1:
            assert h.fw.mode is Mode.ACTIVE and (modes == FORCE).all()
            np.testing.assert_array_equal(f, before)  # not controlled on: the command repeats
    assert h.fw.mode is Mode.FAULT
    assert reasons[-1] == "leg0 strut 2: length and velocity disagree"
    assert h.fw.invalid_readings_used == 0


@pytest.mark.parametrize("n", [4, 9])
def test_a_frozen_load_cell_faults_after_loadcell_frozen_cycles(n):
    h = Harness([f"supervision.loadcell_frozen_cycles={n}"])
    reasons = _reasons(h)
    h.run_until_active()
    h.leg.dither_n = 0.0  # from the next cycle on every cell repeats its value exactly
    h.leg.forces += 1.0
    for _ in range(n):
        h.tick()
        assert h.fw.mode is Mode.ACTIVE
    h.tick()
    assert h.fw.mode is Mode.FAULT and reasons[-1] == "leg0 strut 1: load cell frozen"


def test_a_live_load_cell_does_not_fault():
    h = Harness(["supervision.loadcell_frozen_cycles=2"])
    h.run_until_active()
    for _ in range(20):
        h.tick()
    assert h.fw.mode is Mode.ACTIVE


@pytest.mark.parametrize("n", [5, 9])
def test_force_not_following_the_command_faults_after_force_cycles(n):
    settle = 10
    h = Harness([f"supervision.force_cycles={n}", f"supervision.force_settle_s={settle * 3e-3}"])
    reasons = _reasons(h)
    h.follow = True  # a healthy drive: the load cell reads what was commanded
    h.run_until_active()
    for _ in range(settle + 20):
        h.tick()
    assert h.fw.mode is Mode.ACTIVE
    h.bias[5] = 300.0  # strut 6 carries 300 N more than commanded (or its cell reads so)
    for _ in range(n):  # the first of them still reads the unbiased force
        h.tick()
        assert h.fw.mode is Mode.ACTIVE
    h.tick()
    assert h.fw.mode is Mode.FAULT
    assert reasons[-1].startswith("leg0 strut 6: force does not follow its command")


def test_force_tracking_is_not_judged_during_its_settle_time():
    h = Harness(["supervision.force_cycles=1", "supervision.force_settle_s=0.06"])
    h.follow = True
    h.run_until_active()
    h.bias[0] = 300.0
    k = 0
    while h.fw.mode is Mode.ACTIVE and k < 40:
        h.tick()
        k += 1
    assert h.fw.mode is Mode.FAULT and k == 21  # 20 settle cycles after activation's, then judged


def test_no_invalid_reading_reaches_a_controller():
    h = Harness()
    h.run_until_active()
    for k in range(30):
        if k % 4 == 1:
            h.leg.skip.add(k % 6)
        if k % 4 == 3:
            h.leg.bad_crc.add((k + 1) % 6)
        h.tick()
    assert h.fw.mode is Mode.ACTIVE and h.fw.invalid_readings_used == 0


def test_the_control_tasks_recheck_sees_the_readings_of_this_cycle():
    # the control task binds the readings' flag arrays at boot: the HAL must update them in place
    h = Harness()
    bound = [(rx.encoder.reading.valid, rx.force_sensor.reading.valid) for rx in h.fw.rx]
    h.run_until_active()
    for _ in range(3):
        h.tick()
    for rx, (enc, frc) in zip(h.fw.rx, bound, strict=True):
        assert rx.encoder.reading.valid is enc and rx.force_sensor.reading.valid is frc
        assert enc.all() and frc.all()
    assert h.fw.invalid_readings_used == 0
