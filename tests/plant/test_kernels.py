"""plant/kernels.py (compiled) against its numpy reference, on seeded random and edge inputs.

Tolerances: the kernels evaluate the same formulas in another order (and a Cholesky instead of an LU
solve), so they agree to round-off: 1e-9 relative on one substep, 1e-6 m / 1e-4 deg over a second
of rolling over a bump (chaotic contact events amplify round-off; the bound is still far below any
metric's resolution).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from plant import kernels, tyre
from plant.actuator import MODE_BRAKE, MODE_FORCE
from plant.contact import WheelContacts
from plant.robot import make_rig, make_robot
from plant.terrain import load_terrain, read_csv

STEP_CSV = "x_m,z_left_m,z_right_m\n1.0,0.05,0.0\n1.3,0.05,0.02\n1.31,0.0,0.08\n1.6,0.12,0.0\n"


def test_wheel_contact_equals_pymunk_on_bumps_vertices_and_steps(tmp_path):
    f = tmp_path / "step.csv"
    f.write_text(STEP_CSV)
    rng = np.random.default_rng(11)
    for terrain in (load_terrain("speed-bumps"), read_csv(f)):
        wc = WheelContacts(terrain, [0, 1], 0.127)
        xs = np.concatenate([rng.uniform(-1.0, 12.0, 1500), terrain.x_m, terrain.x_m + 0.127])
        for side in (0, 1):
            zs = terrain.height(xs, side) + 0.127 + rng.uniform(-0.03, 0.005, xs.size)
            for x, z in zip(xs, zs, strict=True):
                d_ref, (nx_ref, nz_ref) = wc.query_pymunk(side, x, z)
                d, nx, nz = kernels.wheel_contact(
                    wc.segments[side], wc.counts[side], wc.ceilings[side], x, z, 0.127
                )
                assert d == pytest.approx(d_ref, abs=1e-9), (x, z)
                if d_ref > 1e-9:
                    np.testing.assert_allclose([nx, nz], [nx_ref, nz_ref], atol=1e-7)


def test_tyre_kernels_equal_the_reference_law(params):
    cp, k = params.contact, kernels.constants(params)
    rng = np.random.default_rng(5)
    dt = params.substep_ns * 1e-9
    limit = cp.friction_coeff * 620.0
    cases = [
        (0.0, 0.0, 0.0, 0.0, 0.0, 620.0),  # at rest
        (1e-3, -2e-3, 0.3, -0.1, 0.0, 0.0),  # unloaded
        (limit / cp.longitudinal_stiffness, 0.0, 0.0, 0.0, 0.5, 620.0),  # exactly at the limit
        (0.0, 0.0, 5.0, 5.0, -1.0, 620.0),  # sliding hard, rolling backwards
    ]
    for _ in range(2000):
        cases.append((*rng.normal(0, 3e-3, 2), *rng.normal(0, 0.05, 2), rng.normal(0, 1.0),
                      rng.uniform(0.0, 1500.0)))
    for zx, zy, ux, uy, v, fn in cases:
        ref = tyre.rows(zx, zy, ux, uy, v, fn, dt, cp)
        got = kernels._tyre_rows(k, zx, zy, ux, uy, v, fn, dt)
        np.testing.assert_allclose(got[:4], ref[:4], rtol=1e-12, atol=1e-12)
        assert got[4] == ref[4]
        fx_new, fy_new = ref[0] - ref[2] * ux, ref[1] - ref[3] * uy
        ref_z = tyre.update(zx, zy, ux, uy, fx_new, fy_new, ref[4], v, fn, dt, cp)
        got_z = kernels._tyre_update(k, zx, zy, ux, uy, fx_new, fy_new, ref[4], v, fn, dt)
        np.testing.assert_allclose(got_z, ref_z, rtol=1e-12, atol=1e-15)


def test_drive_kernel_equals_the_reference_speed_loop(params):
    from plant.contact import drive_torque

    w, k = params.wheel, kernels.constants(params)
    dt = params.substep_ns * 1e-9
    lim = w.wheel_torque_limit_nm
    rng = np.random.default_rng(7)
    cases = [
        (0.0, 0.0, 0.0),  # at rest
        (4.0, 4.0, lim),  # no error, integrator at the limit
        (4.0, 0.0, lim),  # stalled and clipped: the integrator holds
        (0.0, 4.0, lim),  # at the limit, error negative: it unwinds
        (4.0, -20.0, -lim),  # at the low limit, error positive: it unwinds
        (0.0, 20.0, -lim),  # clipped low: it holds
        (4.0, 4.0 + 1e-3, -lim),  # not clipped, pushed beyond the limit: clamped
        (4.0, 4.0 - (lim - 1.0) / w.speed_gain_nm_s_per_rad, 1.0),  # exactly at the limit
    ]
    for _ in range(2000):
        cases.append((rng.normal(0, 4.0), rng.normal(0, 4.0), rng.uniform(-lim, lim)))
    for w_ref, spin, integral in cases:
        ref = drive_torque(w_ref, spin, integral, dt, w)
        got = kernels.drive_torque(k, w_ref, spin, integral, dt)
        assert got == ref, (w_ref, spin, integral)
        assert abs(ref[0]) <= lim and abs(ref[1]) <= lim


def test_axial_kernel_equals_the_actuator_bank(params):
    robot = make_robot(params, load_terrain("flat"), seed=0)
    act = robot.mech.act
    rng = np.random.default_rng(2)
    k = kernels.constants(params)
    st = params.strut
    for trial in range(50):
        act.mode[:] = rng.integers(0, 2, act.mode.shape) if trial % 5 else MODE_BRAKE
        act.motor_force_n[:] = rng.normal(0, 800, act.mode.shape)
        lengths = rng.uniform(st.min_length_m - 0.01, st.max_length_m + 0.01, act.mode.shape)
        rates = rng.normal(0, 0.01, act.mode.shape) * (trial % 3 > 0)  # some exactly at rest
        f_ref, c_ref = act.axial(lengths, rates)
        f, c = np.zeros_like(f_ref), np.zeros_like(c_ref)
        kernels._axial(k, lengths, rates, act.mode, act.hold_m, act.motor_force_n, f, c)
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(c, c_ref, rtol=1e-12, atol=1e-9)


def _state(plant):
    m = plant.mech
    return {
        "P": m.P.copy(), "R": m.R.copy(), "nu": m.nu.copy(), "vb": np.array(m.vb),
        "wb": np.array(m.wb), "lengths": np.array(m.lengths), "f_strut": np.array(m.f_strut),
        "fn": np.array(m.fn), "ft": np.array(m.ft), "tyre_z": m.tyre_z.copy(),
        "rates": np.array(m.rates), "theta": m.theta.copy(), "drive_i": m.drive_i.copy(),
        "omega_ref": np.array(m.omega_ref),
    }


def _perturb(plant, rng):
    """A random but physical state: velocities, some struts driven, deflected tyres."""
    m = plant.mech
    m.nu[:] += rng.normal(0, 0.05, m.nu.shape)
    if not m.fixed_base:
        m.vb = m.vb + rng.normal(0, 0.05, 3)
        m.wb = m.wb + rng.normal(0, 0.05, 3)
        m.tyre_z[:] = rng.normal(0, 2e-3, m.tyre_z.shape)  # some beyond the limit: sliding
        m.omega_target = 4.0
        m.omega_ref = 3.9
        lim = plant.params.wheel.wheel_torque_limit_nm
        m.drive_i[:] = rng.uniform(-lim, lim, m.drive_i.shape)  # some at the limit after a step
    drive = rng.random(m.act.mode.shape) < 0.5
    m.act.mode[drive] = MODE_FORCE
    m.act.motor_force_n[:] = rng.normal(0, 300, m.act.mode.shape)
    m.act.last_cmd_ns[:] = 0
    m.kinematics()


@pytest.mark.parametrize("kind", ["robot-flat", "robot-bump", "robot-airborne", "rig"])
def test_one_compiled_substep_equals_the_reference(params, kind):
    seeds = {"robot-flat": 1, "robot-bump": 2, "robot-airborne": 3, "rig": 4}
    rng = np.random.default_rng(seeds[kind])
    for trial in range(10):
        if kind == "rig":
            plant = make_rig(params, seed=0)
        else:
            plant = make_robot(params, load_terrain("speed-bumps" if kind == "robot-bump"
                                                    else "flat"), seed=0)
            if kind == "robot-bump":  # left wheels over bump 1's rising flank and its top
                plant.mech.P[:, 0] += 2.6 + 0.1 * trial
            if kind == "robot-airborne":  # the front-left plate 3 mm up: that wheel off the ground
                plant.mech.P[0, 2] += 0.006
        _perturb(plant, rng)
        twin = copy.deepcopy(plant)
        twin.mech.compiled = False
        dt = plant.substep_ns * 1e-9
        plant.mech.step(0, dt)
        twin.mech.step(0, dt)
        a, b = _state(plant), _state(twin)
        for key in a:
            scale = max(1.0, float(np.abs(b[key]).max()))
            np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-9 * scale, err_msg=key)
        if kind == "robot-airborne":
            assert a["fn"][0] == 0.0 and a["fn"][1:].min() > 0.0


def test_a_second_over_a_bump_compiled_tracks_the_reference(params):
    runs = []
    for compiled in (True, False):
        robot = make_robot(params, load_terrain("speed-bumps"), seed=0)
        robot.mech.compiled = compiled
        robot.mech.P[:, 0] += 1.9  # front wheels 0.1 m before bump 1
        robot.set_drive_speed(0.5)
        robot.advance_to(1_000_000_000)
        runs.append(robot.ground_truth())
    a, b = runs
    assert a.wheel_x_m[0] > 2.55  # the front-left wheel climbed the bump
    np.testing.assert_allclose(a.body_pose[:3], b.body_pose[:3], atol=1e-6)
    np.testing.assert_allclose(np.degrees(a.body_pose[3:]), np.degrees(b.body_pose[3:]), atol=1e-4)
    np.testing.assert_allclose(a.strut_forces, b.strut_forces, atol=1e-3)
    np.testing.assert_allclose(a.contact_normal_n, b.contact_normal_n, atol=1e-3)
