"""firmware/impedance.py: constant (Eqs. 14-19) and adaptive (Eqs. 20-27, 40) impedance."""

from __future__ import annotations

import pytest

from firmware.impedance import (
    AdaptiveImpedance,
    AdaptiveImpedanceParams,
    ConstantImpedance,
    ConstantImpedanceParams,
    ImpedanceError,
    eta_bound,
    impedance_from_table,
)
from hal.config import Table
from hal.errors import ConfigError

# gains for a leg that holds its Z reference stiffly on the 2e5 N/m tyre (the environment is the
# tyre itself); the file's defaults are for the hybrid force/position leg, whose environment is the
# soft control.z_stiffness spring (docs/controllers.md "Whole robot")
STIFF_C = dict(mass_kg=20.0, damping_n_s_per_m=3000.0, stiffness_n_per_m=2.0e4)
STIFF_A = dict(mass_kg=20.0, damping_n_s_per_m=3000.0, eta=0.01)


def spring_ground(ctrl, k_env, x_env, f_r, t_end_s, dt, tau=0.005):
    """1-D spring ground F = k_env (x_env - z), z follows the offset with a first-order lag."""
    z = 0.0
    forces = []
    for _ in range(round(t_end_s / dt)):
        f = max(k_env * (x_env - z), 0.0)
        off = ctrl.step(f, f_r, dt)
        z += (off - z) * dt / tau
        forces.append(f)
    return forces


def test_sign_convention_overload_retracts():
    for c in (ConstantImpedance(ConstantImpedanceParams()),
              AdaptiveImpedance(AdaptiveImpedanceParams())):
        off0 = c.step(640.0, 640.0, 0.003)
        off = [c.step(900.0, 640.0, 0.003) for _ in range(5)][-1]
        assert off > off0  # F above target: the plate moves up (z grows)


def test_constant_settles_to_eq18_error_on_mismatched_spring():
    p = ConstantImpedanceParams(**STIFF_C)
    c = ConstantImpedance(p)
    k_true, x_env_true, f_r = 2.5e5, p.env_touch_offset_m + 0.01, 640.0
    f = spring_ground(c, k_true, x_env_true, f_r, 3.0, 0.003)
    K = p.stiffness_n_per_m
    x_r = p.env_touch_offset_m - f_r / p.env_stiffness_n_per_m  # Eq. (19), nominal environment
    df_ss = K / (K + k_true) * (k_true * (x_env_true - x_r) - f_r)  # Eq. (18)
    assert df_ss > 100.0  # the mismatch matters
    assert f[-1] - f_r == pytest.approx(df_ss, rel=1e-6)


def test_constant_matches_eq19_on_nominal_spring():
    p = ConstantImpedanceParams(**STIFF_C)
    f = spring_ground(ConstantImpedance(p), p.env_stiffness_n_per_m, p.env_touch_offset_m,
                      605.0, 3.0, 0.003)
    assert f[-1] == pytest.approx(605.0, abs=1e-6)


@pytest.mark.parametrize("dt", [0.003, 0.0005])
def test_adaptive_settles_to_zero_error_on_unknown_spring(dt):
    a = AdaptiveImpedance(AdaptiveImpedanceParams(**STIFF_A), period_s=dt)
    f = spring_ground(a, 2.5e5, 0.0132, 640.0, 5.0, dt)
    assert f[0] - 640.0 > 2000.0  # starts far off (the nominal environment is wrong)
    assert f[-1] == pytest.approx(640.0, abs=1e-2)
    assert a.state.w == pytest.approx(0.0, abs=1e-6)


def test_adaptive_matches_hand_iteration_of_eqs_26_27():
    # m = 10 kg, b = 1000 N s/m, eta = 0.1, T = 0.01 s (bound b T/(b T + m) = 0.5)
    a = AdaptiveImpedance(AdaptiveImpedanceParams(
        mass_kg=10.0, damping_n_s_per_m=1000.0, eta=0.1,
        max_offset_m=10.0, max_rate_m_per_s=10.0), period_s=0.01)
    # n = 1: F = 700, F_r = 600 -> df = 100; w(1) = 0 (no previous sample)
    #   e_dd = (100 - 1000 (0 + 0)) / 10 = 10;  e_d = 0.1;  e = 0.001
    assert a.step(700.0, 600.0, 0.01) == pytest.approx(0.001)
    assert (a.state.w, a.state.e_dot) == (0.0, pytest.approx(0.1))
    # n = 2: F = 650 -> df = 50; w(2) = 0 + 0.1 (600 - 700) / 1000 = -0.01
    #   e_dd = (50 - 1000 (0.1 - 0.01)) / 10 = -4;  e_d = 0.1 - 0.04 = 0.06;  e = 0.0016
    assert a.step(650.0, 600.0, 0.01) == pytest.approx(0.0016)
    assert a.state.w == pytest.approx(-0.01)
    # n = 3: F = 600 -> df = 0; w(3) = -0.01 + 0.1 (600 - 650) / 1000 = -0.015
    #   e_dd = (0 - 1000 (0.06 - 0.015)) / 10 = -4.5;  e_d = 0.015;  e = 0.00175
    assert a.step(600.0, 600.0, 0.01) == pytest.approx(0.00175)
    assert a.state.w == pytest.approx(-0.015)
    assert a.state.e_dot == pytest.approx(0.015)


def test_eta_outside_eq40_is_refused_with_the_bound():
    d = dict(mass_kg=20.0, damping_n_s_per_m=3000.0, eta=0.5,
             max_offset_m=0.12, max_rate_m_per_s=0.5)
    bound = eta_bound(3000.0, 20.0, 0.003)
    assert bound == pytest.approx(9.0 / 29.0)
    with pytest.raises(ConfigError, match=r"'impedance.adaptive.eta'.*0.310345"):
        AdaptiveImpedanceParams.from_table(Table(d, "params.toml", "impedance.adaptive"),
                                           period_s=0.003)
    # the period is the run's: without it the table alone passes, the controller refuses it
    loose = AdaptiveImpedanceParams.from_table(Table(d, "params.toml", "impedance.adaptive"))
    with pytest.raises(ImpedanceError, match=r"0.310345"):
        AdaptiveImpedance(loose, period_s=0.003)
    with pytest.raises(ConfigError, match=r"'x.period_s'"):  # the period is not the file's
        AdaptiveImpedanceParams.from_table(Table(dict(d, period_s=0.003), "p.toml", "x"))
    with pytest.raises(ConfigError, match=r"eta"):
        AdaptiveImpedanceParams.from_table(Table(dict(d, eta=0.0), "p.toml", "x"))
    ok = AdaptiveImpedanceParams.from_table(Table(dict(d, eta=0.05), "p.toml", "x"),
                                            period_s=0.003)
    # valid at 3 ms, not at 0.5 ms (bound 1.5/21.5 = 0.0698 < 0.1)
    with pytest.raises(ConfigError, match=r"0.0697674"):
        AdaptiveImpedanceParams.from_table(Table(dict(d, eta=0.1), "p.toml", "x"),
                                           period_s=0.0005)
    with pytest.raises(ImpedanceError, match=r"Eq\. \(40\)"):
        AdaptiveImpedance(AdaptiveImpedanceParams(eta=0.1)).step(600.0, 600.0, 0.0005)
    assert ok.eta == 0.05


def test_limits_and_reset():
    a = AdaptiveImpedance(AdaptiveImpedanceParams(max_offset_m=0.01, max_rate_m_per_s=0.2))
    for _ in range(500):
        off = a.step(5000.0, 600.0, 0.003)
        assert abs(a.state.e_dot) <= 0.2
    assert off == pytest.approx(0.01)
    a.reset()
    assert (a.state.e, a.state.e_dot, a.state.w) == (0.0, 0.0, 0.0)
    c = ConstantImpedance(ConstantImpedanceParams(max_offset_m=0.02))
    for _ in range(500):
        off = c.step(0.0, 600.0, 0.003)
    assert off == pytest.approx(-0.02)


def test_table_with_both_subtables():
    doc = {
        "constant": dict(mass_kg=20.0, damping_n_s_per_m=3000.0, stiffness_n_per_m=2e4,
                         env_stiffness_n_per_m=2e5, env_touch_offset_m=0.0032,
                         max_offset_m=0.12, max_rate_m_per_s=0.5),
        "adaptive": dict(mass_kg=20.0, damping_n_s_per_m=3000.0, eta=0.01,
                         max_offset_m=0.12, max_rate_m_per_s=0.5),
    }
    c, a = impedance_from_table(Table(doc, "p.toml", "impedance"))
    assert c.stiffness_n_per_m == 2e4 and a.eta == 0.01
    with pytest.raises(ConfigError, match=r"'impedance.stray' is not a known parameter"):
        impedance_from_table(Table(dict(doc, stray=1), "p.toml", "impedance"))


def test_default_gains_track_a_moving_soft_environment():
    """File defaults on the hybrid leg's environment: the Z spring (6000 N/m) in series with the
    tyre, its far end rising at 0.16 m/s (bump 1's flank at 0.5 m/s). The adaptive term w removes
    the ramp error b·v that the constant law (and a plain integrator) keeps."""
    k_s, dt, v, f_r = 1.0 / (1 / 6000.0 + 1 / 2.0e5), 0.003, 0.16, 630.0

    def ramp(ctrl):
        x_env, z, errs = f_r / k_s, 0.0, []
        for _ in range(round(0.5 / dt)):  # 8 cm, like bump 1 (the stroke clamp is 12 cm)
            x_env += v * dt
            f = k_s * (x_env - z)
            z = ctrl.step(f, f_r, dt)
            errs.append(f - f_r)
        return errs

    ea = ramp(AdaptiveImpedance(AdaptiveImpedanceParams()))
    ec = ramp(ConstantImpedance(ConstantImpedanceParams(env_touch_offset_m=0.0,
                                                        env_stiffness_n_per_m=k_s)))
    b = AdaptiveImpedanceParams().damping_n_s_per_m
    assert abs(ea[-1]) < 0.1 * b * v  # type 2: the ramp error dies out
    assert ec[-1] > b * v  # the constant law's K keeps pulling back: a growing error


@pytest.mark.parametrize("law", ["constant", "adaptive"])
def test_hold_keeps_the_offset_while_the_struts_are_saturated(law):
    def make():
        return (ConstantImpedance(ConstantImpedanceParams()) if law == "constant"
                else AdaptiveImpedance(AdaptiveImpedanceParams(), 0.003))

    free, held = make(), make()
    for c in (free, held):
        for _ in range(5):
            c.step(900.0, 640.0, 0.003)  # overloaded: the offset grows (retract)
    start = held.z_offset_m
    w0 = held.state.w
    for _ in range(20):
        free.step(900.0, 640.0, 0.003)
        held.step(900.0, 640.0, 0.003, hold=True)
    assert held.z_offset_m == start and held.state.w == w0  # nothing integrated
    assert free.z_offset_m > start + 1e-4  # the same error keeps moving a free loop
    # released, it integrates again from where it was (no jump: within one step's rate clamp)
    nxt = held.step(900.0, 640.0, 0.003)
    assert start < nxt <= start + held.p.max_rate_m_per_s * 0.003 + 1e-12
