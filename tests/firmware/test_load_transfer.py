"""firmware/load_transfer.py: the force targets' load transfer from the IMU's specific force."""

from dataclasses import replace

import numpy as np
import pytest

from firmware.load_transfer import LoadTransfer, transfer_matrix
from firmware.params import load_params
from hal.errors import ConfigError

G = 9.81
DT = 0.003
REST = np.array([0.03, -0.02, G])  # at rest, with an accelerometer bias on x and y
TARGETS = np.array([636.1, 604.3, 633.7, 601.9])  # support forces at enable, N


def _built(enabled: bool = True, cutoff_hz: float | None = None) -> LoadTransfer:
    fw = load_params(hardware="robot")
    lt = fw.controllers.control.load_transfer
    lt = replace(lt, enabled=enabled, lateral=True, cutoff_hz=cutoff_hz or lt.cutoff_hz)
    mp = fw.controllers.mpc
    return LoadTransfer(lt, mp.body_mass_kg, mp.body_base_z_m, fw.geometry.neutral_height_m,
                        fw.plate.mass_kg)


def _mass_height() -> float:
    """M h from the firmware's own parameters, independently of the module."""
    fw = load_params(hardware="robot")
    lt, mp = fw.controllers.control.load_transfer, fw.controllers.mpc
    h_plate = lt.wheel_below_plate_m
    h_body = -mp.body_base_z_m + fw.geometry.neutral_height_m + h_plate
    return mp.body_mass_kg * h_body + 4 * fw.plate.mass_kg * h_plate


def _settle(lt: LoadTransfer, accel: np.ndarray, seconds: float = 3.0) -> np.ndarray:
    for _ in range(int(seconds / DT)):
        out = lt.update(accel, DT)
    return out.copy()


def test_zero_at_enable_despite_the_accelerometer_bias():
    lt = _built()
    _settle(lt, REST)
    lt.reset(TARGETS)
    assert np.all(lt.delta == 0.0)
    assert np.allclose(_settle(lt, REST), 0.0, atol=1e-9)
    assert [lt.target(i) for i in range(4)] == pytest.approx(TARGETS, abs=1e-9)


def test_a_constant_forward_specific_force_loads_the_hind_legs_by_m_h_f_over_l():
    lt = _built()
    _settle(lt, REST)
    lt.reset(TARGETS)
    fx = 1.0  # the drive ramp, m/s²
    d = _settle(lt, REST + np.array([fx, 0.0, 0.0]))
    wheelbase = load_params(hardware="robot").controllers.control.load_transfer.wheelbase_m
    per_leg = _mass_height() * fx / (2 * wheelbase)
    assert per_leg == pytest.approx(166.0, rel=0.05)  # 331 kg m x 1 m/s² / 2 m
    # LF, LH, RF, RH: the front ones unload, the hind ones load
    np.testing.assert_allclose(d, [-per_leg, per_leg, -per_leg, per_leg], rtol=1e-6)
    assert abs(d.sum()) < 1e-9
    assert lt.target(1) == pytest.approx(TARGETS[1] + per_leg)


def test_a_constant_left_specific_force_loads_the_right_legs_by_m_h_f_over_w():
    lt = _built()
    _settle(lt, REST)
    lt.reset(TARGETS)
    fy = 0.5
    d = _settle(lt, REST + np.array([0.0, fy, 0.0]))
    track = load_params(hardware="robot").controllers.control.load_transfer.track_m
    per_leg = _mass_height() * fy / (2 * track)
    np.testing.assert_allclose(d, [-per_leg, -per_leg, per_leg, per_leg], rtol=1e-6)
    assert abs(d.sum()) < 1e-9


def test_least_norm_split_balances_force_and_moments_for_any_wheel_layout():
    x = np.array([0.55, -0.45, 0.5, -0.5])
    y = np.array([0.4, 0.45, -0.45, -0.4])
    m = transfer_matrix(x, y, 300.0)
    f = np.array([0.7, -0.3])
    d = m @ f
    assert d.sum() == pytest.approx(0.0, abs=1e-9)
    assert x @ d == pytest.approx(-300.0 * 0.7)
    assert y @ d == pytest.approx(-300.0 * -0.3)


def test_the_low_pass_keeps_wheel_hop_vibration_out_of_the_targets():
    lt = _built()
    _settle(lt, REST)
    lt.reset(TARGETS)
    t = np.arange(int(2.0 / DT)) * DT
    peak = 0.0
    for tk in t:  # 3 m/s² of the ~28 Hz wheel hop fore-aft, no mean; judged after its onset
        d = lt.update(REST + np.array([3.0 * np.sin(2 * np.pi * 28.0 * tk), 0.0, 0.0]), DT)
        if tk > 0.5:
            peak = max(peak, float(np.max(np.abs(d))))
    unfiltered = _mass_height() * 3.0 / 2.0
    assert peak < 0.25 * unfiltered


def test_off_switch_gives_the_old_targets_exactly():
    lt = _built(enabled=False)
    _settle(lt, REST)
    lt.reset(TARGETS)
    d = _settle(lt, REST + np.array([1.0, 0.5, 0.0]))
    assert np.all(d == 0.0)
    assert [lt.target(i) for i in range(4)] == list(TARGETS)  # bit for bit


def test_the_table_is_validated():
    with pytest.raises(ConfigError, match=r"control\.load_transfer\.cutoff_hz"):
        load_params(overrides=["control.load_transfer.cutoff_hz=0.0"])
    with pytest.raises(ConfigError, match=r"control\.load_transfer\.typo"):
        load_params(overrides=["control.load_transfer.typo=1.0"])


def test_an_axis_the_pose_holding_legs_fix_gets_no_transfer():
    fw = load_params(hardware="robot")
    mp = fw.controllers.mpc
    lt = LoadTransfer(replace(fw.controllers.control.load_transfer, lateral=True),
                      mp.body_mass_kg, mp.body_base_z_m,
                      fw.geometry.neutral_height_m, fw.plate.mass_kg, pitch_free=False)
    _settle(lt, REST)
    lt.reset(TARGETS)
    assert np.all(_settle(lt, REST + np.array([1.0, 0.0, 0.0])) == 0.0)
    d = _settle(lt, REST + np.array([0.0, 0.5, 0.0]))
    assert d[0] < -50.0 and d[3] > 50.0  # the left legs unload, the right ones load


def test_the_lateral_switch_drops_the_roll_term_only():
    fw = load_params(hardware="robot")
    mp = fw.controllers.mpc
    lt = LoadTransfer(replace(fw.controllers.control.load_transfer, lateral=False),
                      mp.body_mass_kg, mp.body_base_z_m, fw.geometry.neutral_height_m,
                      fw.plate.mass_kg)
    _settle(lt, REST)
    lt.reset(TARGETS)
    assert np.all(_settle(lt, REST + np.array([0.0, 0.5, 0.0])) == 0.0)
    assert _settle(lt, REST + np.array([1.0, 0.5, 0.0]))[1] > 100.0
