"""plant/actuator.py: current-loop lag, saturation, friction, pretension, brake, timeout, queue."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.actuator import (
    MODE_BRAKE,
    MODE_FORCE,
    ActuatorBank,
    apply_commands,
    apply_commands_reference,
    lag_into,
)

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


def _state(shape, rng):
    mode = rng.integers(0, 2, shape).astype(np.int8)
    return [mode, rng.normal(1.0, 0.1, shape), rng.normal(0, 100, shape),
            rng.normal(0, 100, shape), rng.integers(0, 10**9, shape).astype(np.int64)]


def test_compiled_command_kernel_matches_the_reference_bit_for_bit():
    """Random due-command batches on (4, 6) drives: repeated struts (the last wins), brake on a
    driven strut (hold taken) and on a braked one (hold kept), saturation, +/-inf, NaN, -0.0,
    the empty batch; every array and the (driven, oldest) result equal, byte for byte."""
    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, -0.0, 0.0, 700.0, -700.0, 1e9]
    for trial in range(300):
        a, b = _state((4, 6), rng), None
        b = [x.copy() for x in a]
        n = int(rng.integers(0, 30)) if trial else 0
        legs = rng.integers(0, 4, n).astype(np.int64)
        struts = rng.integers(0, 6, n).astype(np.int64)
        forces = rng.normal(0, 800, n)
        pick = rng.random(n) < 0.2
        forces[pick] = rng.choice(specials, int(pick.sum()))
        modes = rng.integers(0, 2, n).astype(np.int64)
        if trial == 1:
            modes[:] = MODE_BRAKE  # nothing driven afterwards, unless it was before
            a[0][:] = b[0][:] = MODE_BRAKE
        lengths = rng.normal(1.0, 0.05, (4, 6))
        t = int(rng.integers(0, 10**12))
        ra = apply_commands(*a, lengths, legs, struts, forces, modes, t, 700.0)
        rb = apply_commands_reference(*b, lengths, legs, struts, forces, modes, t, 700.0)
        assert (bool(ra[0]), int(ra[1]) if ra[0] else 0) == rb
        for x, y in zip(a, b, strict=True):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


def test_bank_update_is_the_same_compiled_or_on_the_reference(params):
    banks = [ActuatorBank(2, params.actuator, params.strut, np.full((2, 6), 1.0)) for _ in "ab"]
    banks[1].compiled = False
    rng = np.random.default_rng(2)
    lengths = np.full((2, 6), 1.0)
    for k in range(400):
        t = k * DT_NS
        for _ in range(int(rng.integers(0, 8))):
            cmd = (int(rng.integers(0, 2)), int(rng.integers(0, 6)), float(rng.normal(0, 900)),
                   int(rng.random() < 0.8), t + int(rng.integers(0, 3 * DT_NS)))
            for bank in banks:
                bank.command(*cmd)
        lengths = lengths + rng.normal(0, 1e-4, lengths.shape)
        for bank in banks:
            bank.update(t, DT, lengths)
        x, y = banks
        for name in ("mode", "hold_m", "force_cmd_n", "motor_force_n", "last_cmd_ns"):
            assert getattr(x, name).tobytes() == getattr(y, name).tobytes(), (k, name)
        assert x._deadline_ns == y._deadline_ns


def test_compiled_lag_step_is_the_numpy_expression_bit_for_bit():
    """motor += alpha (target - motor): compiled in place == numpy, including values where a
    fused multiply-add would round differently."""
    rng = np.random.default_rng(4)
    for alpha in (0.0, 1.0, 0.0951625819640404, float(-np.expm1(-250e-6 / 1.3e-3))):
        for _ in range(50):
            motor = rng.normal(0, 1, (4, 6)) * 10.0 ** rng.integers(-8, 4, (4, 6))
            target = motor + rng.normal(0, 1, (4, 6)) * 10.0 ** rng.integers(-12, 3, (4, 6))
            want = motor + alpha * (target - motor)
            lag_into(motor, target, alpha)
            assert motor.tobytes() == want.tobytes()
