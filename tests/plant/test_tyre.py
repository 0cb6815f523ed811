"""plant/tyre.py against textbook tyre behaviour (Pacejka, Tyre and Vehicle Dynamics, Ch. 3 and 7).

The wheel here is a point mass on its tyre (lateral degree of freedom; rolling forward at a set
speed with no longitudinal slip), integrated exactly as plant/rigid_body.py does: the tyre's row
`F = f - c u'` solved implicitly with the mass, then the carcass updated from the new slip velocity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant import tyre

DT = 2.5e-4
FN = 620.0  # a standing wheel's load (N)
M = 6.4  # plate with its wheel group (kg)


def _step(p, m, y, v, zy, v_roll, q, fn=FN):
    """One substep of the mass on its tyre; returns (y, v, zy, F_y, sliding)."""
    _, f_y, _, c_y, sliding = tyre.rows(0.0, zy, 0.0, v, v_roll, fn, DT, p)
    v = (m * v + DT * (q + f_y)) / (m + DT * c_y)
    force = f_y - c_y * v
    _, zy = tyre.update(0.0, zy, 0.0, v, 0.0, force, sliding, v_roll, fn, DT, p)
    return y + DT * v, v, zy, force, sliding


def _kinematic(p, u_y, v_roll, steps, zy=0.0):
    """Rim moved sideways at the imposed slip velocity u_y (m/s): tyre force history (N)."""
    out = np.empty(steps)
    for i in range(steps):
        _, f_y, _, c_y, sliding = tyre.rows(0.0, zy, 0.0, u_y, v_roll, FN, DT, p)
        out[i] = f_y - c_y * u_y
        _, zy = tyre.update(0.0, zy, 0.0, u_y, 0.0, out[i], sliding, v_roll, FN, DT, p)
    return out


def test_standing_wheel_is_a_spring_of_the_carcass_stiffness_until_it_slides_at_mu_fn(params):
    p = params.contact
    u = 1e-3  # rim pushed sideways quasi-statically, 1 mm/s
    f = -_kinematic(p, u, 0.0, 40_000)  # 10 s: 10 mm of rim travel
    y = u * DT * np.arange(1, f.size + 1)
    limit = p.friction_coeff * FN
    elastic = f < 0.9 * limit
    slope = np.polyfit(y[elastic], f[elastic], 1)[0]
    assert slope == pytest.approx(p.lateral_stiffness, rel=0.01)
    slide_at = limit / p.lateral_stiffness  # 5 mm at these values
    assert y[-1] > 1.5 * slide_at
    np.testing.assert_allclose(f[y > 1.1 * slide_at], limit, rtol=1e-9)
    assert f.max() <= limit * (1 + 1e-9)


def test_lateral_force_builds_over_the_relaxation_length_after_a_slip_angle_step(params):
    p = params.contact
    v, alpha = 1.0, math.radians(2.0)
    sigma = p.lateral_relaxation_m
    f = _kinematic(p, v * math.tan(alpha), v, round(8 * sigma / v / DT))
    x = v * DT * np.arange(1, f.size + 1)  # distance rolled since the step
    steady = -p.lateral_stiffness * sigma * math.tan(alpha)  # -C_Falpha tan(alpha)
    assert abs(steady) < 0.9 * p.friction_coeff * FN  # the step stays in the linear range
    assert f[-1] == pytest.approx(steady, rel=0.005)
    ratio = np.interp([sigma, 2 * sigma], x, f / steady)
    np.testing.assert_allclose(ratio, [1 - math.exp(-1), 1 - math.exp(-2)], atol=0.01)
    # the same slip angle at twice the speed builds over the same distance, not the same time
    f2 = _kinematic(p, 2 * v * math.tan(alpha), 2 * v, round(8 * sigma / (2 * v) / DT))
    x2 = 2 * v * DT * np.arange(1, f2.size + 1)
    assert np.interp(sigma, x2, f2 / steady) == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_stick_slip_transitions_do_not_chatter(params):
    """A standing wheel pushed by a slow sinusoidal force of 1.5 mu F_n: stick, slide, stick."""
    p = params.contact
    limit = p.friction_coeff * FN
    period = 2.0
    y = v = zy = 0.0
    forces, modes = [], []
    for i in range(round(2 * period / DT)):
        q = 1.5 * limit * math.sin(2 * math.pi * i * DT / period)
        y, v, zy, force, sliding = _step(p, M, y, v, zy, 0.0, q)
        forces.append(force)
        modes.append(sliding)
    forces, modes = np.array(forces), np.array(modes)
    switches = np.nonzero(modes[1:] != modes[:-1])[0]
    assert switches.size >= 4 and modes.mean() > 0.2  # it really stuck and slid, both ways
    # After a slide stops the mass rings on the carcass spring (~20 Hz) and may slip again: a
    # physical stick-slip. Chatter would be a switch every substep or two; demand >= 5 ms dwell.
    assert np.diff(switches).min() * DT >= 5e-3, np.diff(switches).min()
    assert np.abs(forces).max() <= limit * 1.01
    # the force is continuous across every switch (no jump of more than a slide step's worth)
    assert np.abs(np.diff(forces)[switches]).max() < 0.05 * limit


def test_free_rolling_wheel_lateral_oscillation_decays_and_energy_is_never_created(params):
    """A wheel on a lateral spring (a leg's side stiffness) rolling at 0.5 m/s, let go 2 mm out."""
    p = params.contact
    k_s = 2.0e4
    y, v, zy = 0.002, 0.0, 0.0
    zy = -k_s * y / p.lateral_stiffness  # let go from rest: carcass carrying the spring's force

    def energy():
        return 0.5 * M * v * v + 0.5 * k_s * y * y + 0.5 * p.lateral_stiffness * zy * zy

    e0 = e = energy()
    for _ in range(round(1.0 / DT)):
        y, v, zy, _, _ = _step(p, M, y, v, zy, 0.5, -k_s * y)
        e_new = energy()
        assert e_new <= e * (1 + 1e-9) + 1e-12
        e = e_new
    assert e < 0.05 * e0  # measured 1.6 % after 1 s


def test_an_unloaded_wheel_has_no_tangential_force_and_no_carcass_memory(params):
    p = params.contact
    f_x, f_y, c_x, c_y, sliding = tyre.rows(1e-3, 1e-3, 0.1, 0.1, 0.5, 0.0, DT, p)
    assert (f_x, f_y, c_x, c_y, sliding) == (0.0, 0.0, 0.0, 0.0, True)
    assert tyre.update(1e-3, 1e-3, 0.1, 0.1, 0.0, 0.0, True, 0.5, 0.0, DT, p) == (0.0, 0.0)


def test_halving_the_rolling_resistance_regularisation_moves_a_bump_crossing_under_1pct():
    """The only regularisation left in the tyre (sign of r omega) does not decide the result."""
    from plant.params import load_robot
    from plant.robot import make_robot
    from plant.terrain import load_terrain

    out = []
    for v_eps in (0.01, 0.005):
        p = load_robot(overrides=(f"contact.rolling_reg_velocity_mps={v_eps}",))
        robot = make_robot(p, load_terrain("speed-bumps"), seed=0)
        robot.mech.P[:, 0] += 1.9  # front wheels 0.1 m before bump 1
        robot.set_drive_speed(0.5)
        pitch, roll, load = [], [], []
        for i in range(1, 601):  # 1.8 s in 3 ms steps: the front wheel over the bump's crest
            robot.advance_to(i * 3_000_000)
            gt = robot.ground_truth()
            pitch.append(gt.body_pose[4])
            roll.append(gt.body_pose[3])
            load.append(gt.support_n[0])
        out.append((gt.distance_m, np.ptp(pitch), np.ptp(roll), np.ptp(load)))
        # steady rolling on flat ground: the speed loops' integrators carry the rolling resistance
        robot = make_robot(p, load_terrain("flat"), seed=0)
        robot.set_drive_speed(0.5)
        speed = []
        for i in range(1, 1001):
            robot.advance_to(i * 3_000_000)
            speed.append(robot.mech.vb[0])
        out[-1] += (0.5 - np.mean(speed[-100:]), robot.mech.drive_i.mean())
    a, b = out
    assert a[1] > math.radians(0.3)  # the body really rocked over the bump (0.37 deg)
    torque = p.wheel.radius_m * p.contact.rolling_resistance_coeff * 620.0
    assert a[5] == pytest.approx(torque, rel=0.05)  # the loops really carry the rolling resistance
    assert abs(a[4]) < 0.002  # and hold the speed (a P loop alone: 0.015 m/s of droop)
    np.testing.assert_allclose(b[:4], a[:4], rtol=0.01)
    np.testing.assert_allclose(b[5], a[5], rtol=0.01)


def test_rolling_robot_kicked_sideways_settles(params):
    """The whole plant (braked legs) rolling at 0.5 m/s, plates and body kicked sideways and in
    roll: the lateral motion on the tyres decays (no energy from the tyre rows)."""
    from plant.robot import make_robot
    from plant.terrain import load_terrain

    robot = make_robot(params, load_terrain("flat"), seed=0)
    robot.set_drive_speed(0.5)
    robot.advance_to(1_000_000_000)
    m = robot.mech
    m.nu[:, 1] += 0.05
    m.wb = m.wb + np.array([0.05, 0.0, 0.0])
    vy = []
    for i in range(1, 8001):
        robot.advance_to(1_000_000_000 + i * robot.substep_ns)
        vy.append(np.r_[m.nu[:, 1], m.wb[0]])
    vy = np.abs(np.array(vy))
    early, late = vy[:800].max(axis=0), vy[-800:].max(axis=0)
    assert np.all(late < 0.01 * early), late / early  # measured ~1e-3 after 2 s
