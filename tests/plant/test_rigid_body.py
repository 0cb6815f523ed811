"""plant/rigid_body.py on the single-leg rig: free fall, equilibrium, energy, end-stops."""

from __future__ import annotations

import numpy as np
import pytest

from plant.actuator import MODE_BRAKE, MODE_FORCE
from plant.geometry import euler_zyx, orthonormalize, rot_zyx, rotvec_matrix
from plant.params import load_robot
from plant.robot import make_rig

from .conftest import NO_FRICTION

CYCLE_NS = 3_000_000


def _command_all(rig, forces, mode, t_ns):
    for i in range(6):
        rig.command_strut(0, i, float(forces[i]), mode, t_ns)


def _run(rig, forces, until_ns, mode=MODE_FORCE, every_ns=CYCLE_NS, log=None):
    t = rig.t_ns
    while t < until_ns:
        _command_all(rig, forces, mode, t)
        t += every_ns
        rig.advance_to(t)
        if log is not None:
            log.append(rig.ground_truth())


def test_plate_falls_at_g_when_the_struts_transmit_nothing(frictionless):
    rig = make_rig(frictionless, seed=0)
    z0 = rig.ground_truth().plate_poses[0, 2]
    log = []
    _run(rig, np.zeros(6), 99_000_000, log=log)
    g, dt = frictionless.gravity_mps2, frictionless.substep_ns * 1e-9
    for gt in log:
        t = gt.t_ns * 1e-9
        assert gt.plate_twists[0, 2] == pytest.approx(-g * t, rel=1e-9)  # symplectic Euler: v exact
        assert gt.plate_poses[0, 2] - z0 == pytest.approx(
            -0.5 * g * t * t, abs=0.5 * g * dt * t + 1e-12
        )
        np.testing.assert_allclose(gt.plate_poses[0, [0, 1, 3, 4, 5]], 0.0, atol=1e-12)
        np.testing.assert_allclose(gt.strut_forces, 0.0, atol=1e-9)


def _balancing_forces(p):
    """Strut forces holding the plate at neutral, from the geometry (this test's own math)."""
    ra, rb, h = 0.244, 0.170, 0.976
    aa = np.radians([10.0, 110.0, 130.0, 230.0, 250.0, 350.0])
    ba = np.radians([50.0, 70.0, 170.0, 190.0, 290.0, 310.0])
    a = np.stack([ra * np.cos(aa), ra * np.sin(aa), np.zeros(6)], 1)
    b = np.stack([rb * np.cos(ba), rb * np.sin(ba), np.zeros(6)], 1)
    lvec = np.array([0, 0, -h]) + b - a
    s = lvec / np.linalg.norm(lvec, axis=1)[:, None]
    jac = np.vstack([s.T, np.cross(b, s).T])
    return np.linalg.solve(jac, [0, 0, p.plate_mass_kg * p.gravity_mps2, 0, 0, 0])


def test_rig_hangs_in_equilibrium_under_the_forces_that_balance_gravity(frictionless):
    f = _balancing_forces(frictionless)
    assert (f < 0).all()  # the hanging rig is in tension
    rig = make_rig(frictionless, seed=0)
    _run(rig, f, 300_000_000)
    pose = rig.ground_truth().plate_poses[0]
    np.testing.assert_allclose(pose, [0, 0, -0.976, 0, 0, 0], atol=1e-7)
    # and the test can fail: 2 % less force lets the plate sink visibly
    rig = make_rig(frictionless, seed=0)
    _run(rig, 0.98 * f, 300_000_000)
    assert rig.ground_truth().plate_poses[0, 2] < -0.976 - 0.005


def _oscillation_energies(damping: float, duration_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Total and kinetic energy (J) of the rig plate ringing on its braked struts."""
    p = load_robot(
        overrides=(
            *NO_FRICTION,
            "actuator.pretension_n=0.0",
            f"actuator.brake_damping_n_s_per_m={damping}",
            "actuator.brake_stiffness_n_per_m=2.0e5",  # omega_max*dt ~ 0.1
        )
    )
    rig = make_rig(p, seed=0)
    # knock the plate: 9 ms of unbalanced, tilting strut forces, then brake where it is
    _run(rig, np.array([30.0, -30.0, 0.0, 0.0, 0.0, 0.0]), 9_000_000)
    _command_all(rig, np.zeros(6), MODE_BRAKE, rig.t_ns)
    rig.advance_to(rig.t_ns + p.substep_ns)
    hold = rig.actuators.hold_m[0].copy()
    k, m, g, inertia = (
        p.actuator.brake_stiffness,
        p.plate_mass_kg,
        p.gravity_mps2,
        p.plate_inertia_kgm2,
    )
    total, kinetic = [], []

    def record(gt):
        v, w = gt.plate_twists[0, :3], gt.plate_twists[0, 3:]
        r = rot_zyx(*gt.plate_poses[0, 3:])
        kin = 0.5 * m * v @ v + 0.5 * w @ (r @ np.diag(inertia) @ r.T) @ w
        pot = m * g * gt.plate_poses[0, 2] + 0.5 * k * np.sum((gt.strut_lengths[0] - hold) ** 2)
        kinetic.append(kin)
        total.append(kin + pot)

    rig.listener = record
    rig.advance_to(rig.t_ns + duration_ns)
    return np.array(total), np.array(kinetic)


def test_energy_is_conserved_without_damping_or_friction():
    """Plate ringing on its braked struts (six springs), dampers and friction off, 2 s = 8000
    substeps.

    Symplectic Euler keeps a nearby energy exactly, so the true energy ripples by ~omega*dt of the
    oscillation energy but does not drift: ripple < 15 %, drift of the mean < 0.5 % of it.
    """
    e, kin = _oscillation_energies(damping=0.0, duration_ns=2_000_000_000)
    e_osc = kin.max()
    assert e_osc > 1e-3  # the knock did set it ringing
    assert np.ptp(e) < 0.15 * e_osc
    assert abs(e[-400:].mean() - e[:400].mean()) < 0.005 * e_osc
    # the measure is sensitive: the default brake damper dissipates the oscillation
    e_damped, kin_damped = _oscillation_energies(damping=20.0, duration_ns=300_000_000)
    assert e_damped[0] - e_damped[-100:].mean() > 0.5 * kin_damped.max()


def test_end_stops_hold_the_strut_inside_its_stroke(params):
    s = params.strut
    rig = make_rig(params, seed=0)
    log = []
    _run(rig, np.full(6, 2000.0), 300_000_000, log=log)  # full push: the plate is driven down
    lengths = np.array([gt.strut_lengths[0] for gt in log])
    assert lengths.max() > s.max_length_m  # it did reach the stop
    assert lengths.max() < s.max_length_m + 0.01  # and never went through it
    assert lengths[-1].max() < s.max_length_m + 2 * 2000.0 / s.endstop_stiffness  # settled on it
    log = []
    _run(rig, np.full(6, -2000.0), 600_000_000, log=log)  # full pull: driven up
    lengths = np.array([gt.strut_lengths[0] for gt in log])
    assert lengths.min() < s.min_length_m
    assert lengths.min() > s.min_length_m - 0.01


def test_rotation_helpers():
    r = rot_zyx(0.1, -0.2, 0.3)
    np.testing.assert_allclose(euler_zyx(r), [0.1, -0.2, 0.3], atol=1e-12)
    phi = np.array([[0.001, -0.002, 0.0005], [0.3, 0.2, -0.1], [0.0, 0.0, 0.0]])
    rot = rotvec_matrix(phi)
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-14
    )
    np.testing.assert_allclose(rot @ phi[..., None], phi[..., None], atol=1e-15)  # axis is fixed
    angle = np.arccos((np.trace(rot[1]) - 1) / 2)
    assert angle == pytest.approx(np.linalg.norm(phi[1]), rel=1e-12)
    noisy = r + 1e-6
    fixed = orthonormalize(noisy[None])[0]
    np.testing.assert_allclose(fixed @ fixed.T, np.eye(3), atol=1e-14)
