"""firmware/pi.py: the per-strut PI baseline (P = 25 N/mm, I = 0.1 N/mm per sample)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from firmware.dynamics import forward_dynamics
from firmware.estimator import LegEstimate
from firmware.geometry import PlateParams
from firmware.kinematics import inverse_kinematics, jacobian
from firmware.leg_controller import LegController
from firmware.params import load_params
from firmware.pi import PiController, PiParams
from firmware.references import Hold
from firmware.rotation import euler_rate_matrix_inv
from hal.config import Table
from hal.errors import ConfigError


def run_rig(p: PiParams, target, steps, dt=0.003, friction_n=0.0, mass_factor=1.0):
    """Hanging rig: the plate under Eq. (10), strut friction opposing the strut rates; the true
    plate is `mass_factor` times heavier than the nominal one the PI's feedforward uses."""
    fp = load_params()
    geom, plate = fp.geometry, fp.plate
    true_plate = PlateParams(plate.mass_kg * mass_factor, plate.inertia)
    mpc = fp.controllers.mpc
    pi = PiController(p, geom, plate, mpc.u_min_n, mpc.u_max_n)
    q, nu = geom.neutral_pose(), np.zeros(6)
    est = LegEstimate()
    hist = []
    for _ in range(steps):
        est.pose, est.twist = q.copy(), nu.copy()
        est.lengths = inverse_kinematics(geom, q)[0]
        u = pi.step(target, est, dt)
        assert np.all((u >= pi.u_min_n) & (u <= pi.u_max_n))
        for _ in range(6):
            l_dot = jacobian(geom, q).T @ nu
            f = u - friction_n * np.tanh(l_dot / 1e-3)
            nu = nu + forward_dynamics(geom, true_plate, q, nu, f) * dt / 6
            q = q + np.concatenate([nu[:3], euler_rate_matrix_inv(*q[3:]) @ nu[3:]]) * dt / 6
        hist.append(q.copy())
    return np.array(hist), pi


def test_tracks_constant_setpoint_with_friction_and_mass_mismatch():
    step = np.array([0.004, -0.002, 0.005, 0.0, 0.02, 0.0])
    target = load_params().geometry.neutral_pose() + step
    hist, pi = run_rig(PiParams(), target, 1500, friction_n=5.0, mass_factor=1.2)
    early = np.abs(hist[100] - target).max()
    assert early > 2e-5  # after the transient, P alone leaves the 12.6 N gravity mismatch
    err = np.abs(hist[-1] - target)
    assert err.max() < 2e-6  # the integral removes it
    assert np.abs(pi.integral_n).max() > 1.0


def test_literal_pi_without_damping_is_not_stable_but_damped_is():
    target = load_params().geometry.neutral_pose() + np.array([0.0, 0.0, 0.002, 0.0, 0.0, 0.0])
    h_damped, _ = run_rig(PiParams(), target, 300)
    h_literal, _ = run_rig(PiParams(d_n_s_per_m=0.0), target, 300)
    tail = slice(200, 300)
    step_damped = np.abs(np.diff(h_damped[tail, 2])).max()
    step_literal = np.abs(np.diff(h_literal[tail, 2])).max()
    assert step_damped < 1e-7  # settled (only the integral's slow creep remains)
    assert step_literal > 100 * step_damped  # the literal PI keeps ringing


def test_from_table_and_limits():
    d = dict(p_n_per_mm=25.0, i_n_per_mm=0.1, integral_mode="per_sample", d_n_s_per_m=200.0,
             max_integral_n=200.0, gravity_feedforward=True, accel_feedforward=True)
    assert PiParams.from_table(Table(d, "p.toml", "pi")) == PiParams()
    # the strut-force limit has one owner, [drives]: the PI's table refuses its own copy
    with pytest.raises(ConfigError, match=r"pi.u_max_n"):
        PiParams.from_table(Table(dict(d, u_max_n=700.0), "p.toml", "pi"))
    fp = load_params()
    with pytest.raises(ConfigError, match=r"u_max_n"):
        PiController(PiParams(), fp.geometry, fp.plate, 700.0, -700.0)
    with pytest.raises(ConfigError, match=r"'pi.integral_mode'"):
        PiParams.from_table(Table(dict(d, integral_mode="x"), "p.toml", "pi"))


def test_pi_clamps_to_the_hardware_limit():
    fp = load_params(overrides=["drives.rig.force_limit_n=300.0"])
    lc = LegController(fp.geometry, fp.plate, fp.controllers, kind="pi", outer="off",
                       reference=Hold(), period_s=0.003, delay_s=0.0015)
    assert (lc.pi.u_min_n, lc.pi.u_max_n) == (-300.0, 300.0)
    dz = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    est = LegEstimate()
    q = fp.geometry.neutral_pose()
    est.pose, est.twist, est.lengths = q, np.zeros(6), inverse_kinematics(fp.geometry, q)[0]
    assert np.all(lc.pi.step(q + dz, est, 0.003) == -300.0)  # up: struts shorten, push in
    lc.pi.reset()
    assert np.all(lc.pi.step(q - dz, est, 0.003) == 300.0)


def test_packaged_toml_tables_parse():
    from firmware.gs import GsParams
    from firmware.impedance import impedance_from_table
    from firmware.mpc import MpcParams
    from firmware.params import DEFAULT_PATH
    from hal.config import load_toml

    doc = load_toml(DEFAULT_PATH)
    src = str(DEFAULT_PATH)
    mpc = MpcParams.from_table(Table(doc["mpc"], src, "mpc"), force_limit_n=700.0)
    pi = PiParams.from_table(Table(doc["pi"], src, "pi"))
    gs = GsParams.from_table(Table(doc["gs"], src, "gs"))
    const, adapt = impedance_from_table(Table(doc["impedance"], src, "impedance"))
    assert (mpc.u_min_n, mpc.u_max_n) == (-700.0, 700.0)
    assert (mpc.np, mpc.nc, gs.gain, pi.p_n_per_mm, pi.i_n_per_mm) == (5, 2, 0.12, 25.0, 0.1)
    assert const == type(const)() and adapt == type(adapt)()  # file and code defaults agree
    assert pi == PiParams() and gs == GsParams()
    # the code's MPC defaults are Eq. (13) as printed (outputs = pose); the file adds the twist
    # weight (the documented deviation) and agrees on everything else
    assert any(q > 0 for q in mpc.qv_diag)
    assert replace(mpc, qv_diag=(0.0,) * 6) == MpcParams()
    # the adaptive gain also passes Eq. (40) at the paper-sim period
    impedance_from_table(Table(doc["impedance"], src, "impedance"), period_s=0.0005)


def test_accel_feedforward_adds_the_references_inertial_force():
    fp = load_params()
    geom, plate, mpc = fp.geometry, fp.plate, fp.controllers.mpc
    pi = PiController(fp.controllers.pi, geom, plate, mpc.u_min_n, mpc.u_max_n)
    q = geom.neutral_pose()
    est = LegEstimate()
    est.pose, est.twist, est.lengths = q, np.zeros(6), inverse_kinematics(geom, q)[0]
    static = pi.step(q, est, 0.003)
    pi.reset()
    acc = np.array([2.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    moving = pi.step(q, est, 0.003, np.zeros(6), acc)
    # on the pose, at rest: the extra strut forces give the plate exactly m a (Eq. 10)
    w = jacobian(geom, q) @ (moving - static)
    assert w == pytest.approx([plate.mass_kg * 2.0, 0.0, -plate.mass_kg, 0.0, 0.0, 0.0],
                              abs=1e-9)
    # the paper's PI as printed ignores the reference's motion
    paper = PiController(replace(fp.controllers.pi, accel_feedforward=False), geom, plate,
                         mpc.u_min_n, mpc.u_max_n)
    assert np.array_equal(paper.step(q, est, 0.003, np.zeros(6), acc), static)


def test_the_leg_controller_gives_the_pi_the_references_acceleration_where_it_lands():
    from firmware.references import Sine

    fp = load_params()
    amp, f_hz, delay = 0.01, 2.0, 0.0015
    ref = Sine("x", amp, f_hz, base_pose=fp.geometry.neutral_pose())
    lc = LegController(fp.geometry, fp.plate, fp.controllers, kind="pi", outer="off",
                       reference=ref, period_s=0.003, delay_s=delay)
    t_k = 30_000_000
    twist, accel = lc._ref_motion(t_k)
    w, t = 2 * np.pi * f_hz, t_k * 1e-9 + delay
    assert twist[0] == pytest.approx(amp * w * np.cos(w * t), rel=2e-3)
    assert accel[0] == pytest.approx(-amp * w * w * np.sin(w * t), rel=2e-3)
    assert np.abs(np.r_[twist[1:], accel[1:]]).max() < 1e-12
