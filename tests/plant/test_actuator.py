"""plant/actuator.py: current-loop lag, saturation, friction, pretension, brake, timeout, queue."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.actuator import MODE_BRAKE, MODE_FORCE, ActuatorBank

DT_NS = 250_000
DT = DT_NS * 1e-9


def _bank(params, hold=1.0):
    return ActuatorBank(1, params.actuator, params.strut, np.full((1, 6), hold))


def test_every_drive_starts_braked(params):
    bank = _bank(params)
    assert (bank.mode == MODE_BRAKE).all()


def test_command_takes_effect_at_first_substep_at_or_after_t_apply(params):
    bank = _bank(params)
    lengths = np.full((1, 6), 1.0)
    bank.command(0, 2, 100.0, MODE_FORCE, t_apply_ns=600_000)  # between substeps 500 and 750 us
    bank.update(500_000, DT, lengths)
    assert bank.mode[0, 2] == MODE_BRAKE
    bank.update(750_000, DT, lengths)
    assert bank.mode[0, 2] == MODE_FORCE and bank.force_cmd_n[0, 2] == 100.0


def test_first_order_lag_and_saturation(params):
    bank = _bank(params)
    lengths = np.full((1, 6), 1.0)
    bank.command(0, 0, 5000.0, MODE_FORCE, 0)
    tau = params.actuator.current_loop_tau_s
    n = round(tau / DT)  # 6 substeps = one time constant
    for k in range(n):
        bank.update(k * DT_NS, DT, lengths)
    lim = params.actuator.force_limit_n
    assert bank.motor_force_n[0, 0] == pytest.approx(lim * (1 - math.exp(-1)), rel=1e-9)
    for k in range(n, 40 * n):
        bank.update(k * DT_NS, DT, lengths)
        bank.command(0, 0, 5000.0, MODE_FORCE, k * DT_NS)
    assert bank.motor_force_n[0, 0] == pytest.approx(lim, rel=1e-9)


def test_friction_and_pretension_in_force_mode(params):
    a = params.actuator
    bank = _bank(params)
    bank.mode[:] = MODE_FORCE
    bank.motor_force_n[:] = 500.0
    lengths = np.full((1, 6), 1.0)
    rates = np.array([[0.0, 1e-4, 0.5, -0.5, 0.003, 0.05]])
    f, c = bank.axial(lengths, rates)
    np.testing.assert_allclose(
        f, 500.0 - a.pretension_n
    )  # explicit part: motor force less the tension
    friction = c * rates  # magnitude opposing the motion
    sliding = a.dynamic_friction_coeff * 500.0 + a.friction_floor_n
    assert friction[0, 2] == pytest.approx(sliding, rel=1e-4)
    assert friction[0, 3] == pytest.approx(-sliding, rel=1e-4)
    # near stiction the Stribeck peak reaches the static coefficient
    assert abs(friction[0, 4]) > sliding
    assert abs(friction[0, 4]) < a.static_friction_coeff * 500.0 + a.friction_floor_n
    assert friction[0, 0] == 0.0


def test_brake_holds_the_length_it_had_when_braked(params):
    a = params.actuator
    bank = _bank(params)
    lengths = np.full((1, 6), 1.0)
    bank.command(0, 1, 50.0, MODE_FORCE, 0)
    bank.update(0, DT, lengths)
    lengths[0, 1] = 1.02
    bank.command(0, 1, 0.0, MODE_BRAKE, DT_NS)
    bank.update(DT_NS, DT, lengths)
    assert bank.hold_m[0, 1] == 1.02
    lengths[0, 1] = 1.021
    f, c = bank.axial(lengths, np.zeros((1, 6)))
    assert f[0, 1] == pytest.approx(
        bank.motor_force_n[0, 1] - a.pretension_n - a.brake_stiffness * 0.001
    )
    assert c[0, 1] == a.brake_damping
    # braking a braked drive again keeps the original hold
    bank.command(0, 1, 0.0, MODE_BRAKE, 2 * DT_NS)
    bank.update(2 * DT_NS, DT, lengths)
    assert bank.hold_m[0, 1] == 1.02


def test_a_drive_without_fresh_commands_brakes_after_the_timeout(params):
    timeout = params.actuator.silence_timeout_ns
    bank = _bank(params)
    lengths = np.full((1, 6), 1.0)
    bank.command(0, 4, 200.0, MODE_FORCE, 0)
    t = 0
    while t <= timeout:
        bank.update(t, DT, lengths)
        assert bank.mode[0, 4] == MODE_FORCE
        t += DT_NS
    lengths[0, 4] = 0.95
    bank.update(t, DT, lengths)
    assert bank.mode[0, 4] == MODE_BRAKE and bank.hold_m[0, 4] == 0.95


def test_end_stops_push_back_in_both_modes(params):
    s = params.strut
    bank = _bank(params)
    lengths = np.array([[s.min_length_m - 0.001, s.max_length_m + 0.002, 1.0, 1.0, 1.0, 1.0]])
    bank.hold_m[:] = lengths
    f, c = bank.axial(lengths, np.zeros((1, 6)))
    assert f[0, 0] == pytest.approx(-params.actuator.pretension_n + s.endstop_stiffness * 0.001)
    assert f[0, 1] == pytest.approx(-params.actuator.pretension_n - s.endstop_stiffness * 0.002)
    assert c[0, 0] == pytest.approx(params.actuator.brake_damping + s.endstop_damping)
