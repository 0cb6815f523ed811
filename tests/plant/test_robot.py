"""plant/robot.py: the whole robot standing, rolling, over a bump; determinism; the interface
contract.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from plant.actuator import MODE_BRAKE, MODE_FORCE
from plant.errors import CommandError, PlantError
from plant.geometry import euler_zyx, rot_zyx
from plant.params import load_robot
from plant.robot import make_rig, make_robot
from plant.terrain import load_terrain

# A 5 cm x 40 cm cosine bump under the left wheels, 0.15 m ahead of the front wheel (x = 0.486 m).
BUMP = "x_m,z_left_m,z_right_m\n" + "".join(
    f"{0.636 + 0.4 * u:.4f},{0.025 * (1 - np.cos(2 * np.pi * u)):.6f},0.0\n"
    for u in np.linspace(0, 1, 41)
)


@pytest.fixture(scope="module")
def bump(tmp_path_factory):
    f = tmp_path_factory.mktemp("terrain") / "bump.csv"
    f.write_text(BUMP)
    return load_terrain(str(f))


def test_sideways_com_loads_the_left_wheels_more():
    p = load_robot(overrides=["body.com_lateral_m=0.05"])
    robot = make_robot(p, load_terrain("flat"), seed=1)
    robot.advance_to(200_000_000)
    support = robot.support_forces()
    y = p.body.leg_offsets()[:, 1]  # wheel lines' Y about the CoM
    assert support.sum() == pytest.approx(p.body.total_mass_kg * p.gravity_mps2, rel=1e-6)
    assert support[0] > support[2] + 20 and support[1] > support[3] + 20
    # roll balance about the body's CoM: what each leg carries of the body (its support less its
    # plate's weight) has no moment there
    body_share = support - p.plate_mass_kg * p.gravity_mps2
    assert abs(float(body_share @ y)) < 1e-4 * support.sum()


def test_standing_robot_is_in_equilibrium_and_supports_its_weight(params):
    robot = make_robot(params, load_terrain("flat"), seed=1)
    weight = params.body.total_mass_kg * params.gravity_mps2
    start = robot.ground_truth()
    robot.advance_to(1_000_000_000)
    gt = robot.ground_truth()
    support = robot.support_forces()
    assert support.sum() == pytest.approx(weight, rel=1e-6)  # stated tolerance: 1 ppm after 1 s
    # the CoM sits 14 mm ahead of the wheelbase centre: front legs carry more (paper: LF 640 N, LH
    # 605 N)
    assert support[0] == pytest.approx(support[2]) and support[1] == pytest.approx(support[3])
    assert support[0] > support[1]
    assert support[0] == pytest.approx(636, abs=2) and support[1] == pytest.approx(604, abs=2)
    np.testing.assert_allclose(gt.body_pose, start.body_pose, atol=1e-6)  # no settling, no creep
    np.testing.assert_allclose(gt.body_twist, 0.0, atol=1e-6)
    assert (gt.drive_modes == MODE_BRAKE).all()
    # body height from the neutral leg pose, the wheel radius and the pre-settled tyres
    p = params
    expect = (
        p.wheel.radius_m
        - support.mean() / p.contact.tire_stiffness
        + p.wheel.axle_offset_m
        + p.geometry.neutral_height_m
        - p.body.base_frame_z_m
    )
    assert gt.body_pose[2] == pytest.approx(expect, abs=1e-4)
    np.testing.assert_allclose(gt.plate_poses[:, 2], -p.geometry.neutral_height_m, atol=2e-4)


def _roll(robot, until_ns, v=0.5, log_every_ns=3_000_000):
    robot.set_drive_speed(v)
    out = []
    t = robot.t_ns
    while t < until_ns:
        t += log_every_ns
        robot.advance_to(t)
        out.append(robot.ground_truth())
    return out


def test_rolling_on_flat_ground_reaches_the_commanded_speed(params):
    robot = make_robot(params, load_terrain("flat"), seed=1)
    log = _roll(robot, 2_500_000_000)
    v = log[-1].body_twist[0]
    # PI speed loop: rolling resistance costs no speed (its overshoot after the 0.5 s ramp,
    # +0.06 m/s at 0.8 s, has settled by 2.5 s)
    assert v == pytest.approx(0.5, abs=0.002)
    assert log[-1].distance_m == pytest.approx(sum(g.body_twist[0] for g in log) * 0.003, rel=0.02)
    assert abs(log[-1].body_pose[1]) < 1e-6 and abs(log[-1].body_pose[5]) < 1e-6  # runs straight


@pytest.mark.parametrize("integral", [True, False])
def test_a_loaded_wheel_holds_its_speed(integral):
    """Rolling resistance 0.1 (soft ground: ~8 N m per wheel, 20 % of a P loop's speed at
    0.5 m/s): the PI speed loop holds 0.5 m/s, its integrators carry the load torque r C_rr F_n;
    without the integral action the speed droops by the load over the P gain."""
    overrides = ["contact.rolling_resistance_coeff=0.1"]
    if not integral:
        overrides.append("wheel.speed_integral_gain_nm_per_rad=0.0")
    p = load_robot(overrides=tuple(overrides))
    robot = make_robot(p, load_terrain("flat"), seed=1)
    log = _roll(robot, 3_000_000_000)
    v = np.mean([g.body_twist[0] for g in log[-100:]])  # the last 0.3 s
    w, load = p.wheel, log[-1].support_n
    torque = w.radius_m * p.contact.rolling_resistance_coeff * load  # per wheel, N m
    if integral:
        assert v == pytest.approx(0.5, abs=0.005), v
        np.testing.assert_allclose(robot.mech.drive_i, torque, rtol=0.05)
    else:  # the droop the integrator removes: (load torque / K_p) at the wheel radius
        droop = w.radius_m * torque.mean() / w.speed_gain_nm_s_per_rad
        assert 0.5 - v == pytest.approx(droop, rel=0.1), (v, droop)
        assert droop > 0.08
        assert (robot.mech.drive_i == 0.0).all()


def _plate_world_z(params, gt, leg):
    """World height of plate `leg`'s B origin from the ground truth."""
    r = rot_zyx(*gt.body_pose[3:])
    return (gt.body_pose[:3] + r @ (params.body.leg_offsets()[leg] + gt.plate_poses[leg, :3]))[2]


def test_a_bump_lifts_the_left_front_wheel_pushes_it_back_and_slows_the_robot(params, bump):
    robot = make_robot(params, bump, seed=1)
    log = _roll(robot, 2_400_000_000)
    x_lf = np.array([g.wheel_x_m[0] for g in log])
    v = np.array([g.body_twist[0] for g in log])
    z_lf = np.array([_plate_world_z(params, g, 0) for g in log])
    assert x_lf[-1] > 1.2  # the front wheel went over
    # braked legs: the LF plate rises by the bump height (5 cm; tyre compression varies a few mm)
    assert z_lf.max() - z_lf[0] == pytest.approx(0.05, abs=0.006)
    # on the rising flank the ground pushes the LF wheel back, despite the forward drive torque
    h = 1e-4
    slope = (bump.height(x_lf + h, 0) - bump.height(x_lf - h, 0)) / (2 * h)
    nx, nz = -slope / np.hypot(1, slope), 1 / np.hypot(1, slope)
    fn = np.array([g.contact_normal_n[0] for g in log])
    ft = np.array([g.contact_tangential_n[0] for g in log])
    fx = fn * nx + ft * nz
    rising = (x_lf > 0.66) & (x_lf < 0.82)
    assert fx[rising].mean() < -100.0
    assert (ft[rising] > 0).mean() > 0.8  # while the drive pushes forward through friction
    cruising = (x_lf > 0.55) & (x_lf < 0.63)
    assert v[rising].min() < v[cruising].mean() - 0.1  # and the robot slows down


def _scripted(robot, seed_run: int, n_cycles=60):
    rng = np.random.default_rng(seed_run)
    robot.set_drive_speed(0.3)
    samples = []
    for k in range(n_cycles):
        t = k * 3_000_000
        for leg in range(robot.n_legs):
            for s in range(6):
                robot.command_strut(leg, s, 95.0 + rng.normal(0, 5.0), MODE_FORCE, t + 100_000)
        robot.advance_to(t + 3_000_000)
        samples.append(
            [robot.sample_struts(leg) for leg in range(robot.n_legs)] + [robot.sample_imu()]
        )
    return robot.ground_truth(), samples


def _flat(samples):
    return np.concatenate([np.ravel(x) for cycle in samples for item in cycle for x in item])


def test_same_seed_same_trajectory_bit_for_bit_other_seed_other_noise(params):
    flat = load_terrain("flat")
    gt_a, s_a = _scripted(make_robot(params, flat, seed=5), 0)
    gt_b, s_b = _scripted(make_robot(params, flat, seed=5), 0)
    gt_c, s_c = _scripted(make_robot(params, flat, seed=6), 0)
    assert json.dumps(gt_a.to_dict()) == json.dumps(gt_b.to_dict())
    np.testing.assert_array_equal(_flat(s_a), _flat(s_b))
    assert json.dumps(gt_a.to_dict()) == json.dumps(gt_c.to_dict())  # noise never feeds the physics
    assert not np.array_equal(_flat(s_a), _flat(s_c))


@pytest.mark.slow
def test_halving_the_substep_barely_changes_a_bump_traversal(params, bump):
    """2 s over the bump at 250 us and 125 us: body z within 1 mm, pitch/roll within 0.05 deg."""
    fine = load_robot(overrides=["sim.substep_us=125"])
    a = _roll(make_robot(params, bump, seed=1), 2_000_000_000)
    b = _roll(make_robot(fine, bump, seed=1), 2_000_000_000)
    pa = np.array([g.body_pose for g in a])
    pb = np.array([g.body_pose for g in b])
    assert np.ptp(pa[:, 2]) > 0.005  # the bump did move the body
    assert np.abs(pa[:, 2] - pb[:, 2]).max() < 1e-3
    assert np.abs(pa[:, 0] - pb[:, 0]).max() < 5e-3
    assert np.degrees(np.abs(pa[:, 3:5] - pb[:, 3:5])).max() < 0.05


def test_ground_truth_is_json_able_and_has_the_contract_shapes(params):
    robot = make_robot(params, load_terrain("flat"), seed=0)
    d = robot.ground_truth().to_dict()
    json.dumps(d)
    assert len(d["body_pose"]) == 6 and len(d["plate_poses"]) == 4 and len(d["plate_poses"][0]) == 6
    for key in ("contact_normal_n", "contact_tangential_n", "wheel_x_m", "support_n"):
        assert len(d[key]) == 4
    assert np.array(d["strut_forces"]).shape == (4, 6) and np.array(d["drive_modes"]).shape == (
        4,
        6,
    )
    assert isinstance(d["t_ns"], int) and isinstance(d["distance_m"], float)
    rig = make_rig(params, seed=0)
    assert rig.n_legs == 1 and rig.sample_imu() is None
    assert np.array(rig.ground_truth().to_dict()["plate_poses"]).shape == (1, 6)
    rig.set_drive_speed(1.0)  # a no-op on the rig


def test_ground_truth_angles_are_each_rotations_own_euler_zyx(params):
    """Body and plate angles come from one stacked euler_zyx call: bit for bit the angles of
    each rotation on its own (R_b, and R_b^T R_p of every plate), and a snapshot keeps them."""
    robot = make_robot(params, load_terrain("flat"), seed=0)
    robot.set_drive_speed(0.5)
    for t in (3_000_000, 60_000_000, 150_000_000):
        robot.advance_to(t)
        m = robot.mech
        gt = robot.ground_truth()
        kept = gt.plate_poses.copy()
        assert gt.body_pose[3:].tobytes() == euler_zyx(m.Rb).tobytes()
        for i in range(4):
            want = euler_zyx(np.einsum("ij,jk->ik", m.Rb.T, m.Rp[i]))
            assert gt.plate_poses[i, 3:].tobytes() == want.tobytes()
        robot.ground_truth()
        assert gt.plate_poses.tobytes() == kept.tobytes()
    rig = make_rig(params, seed=0)
    rig.advance_to(3_000_000)
    want = euler_zyx(np.einsum("ij,jk->ik", rig.mech.Rb.T, rig.mech.Rp[0]))
    assert rig.ground_truth().plate_poses[0, 3:].tobytes() == want.tobytes()


def test_listener_sees_every_substep(params):
    rig = make_rig(params, seed=0)
    seen = []
    rig.listener = lambda gt: seen.append(gt.t_ns)
    rig.advance_to(3_000_000)
    assert seen == list(range(250_000, 3_000_001, 250_000))


def test_contract_violations_are_refused(params):
    rig = make_rig(params, seed=0)
    with pytest.raises(CommandError, match="not a multiple of the substep"):
        rig.advance_to(100_000)
    rig.advance_to(500_000)
    with pytest.raises(CommandError, match="already at"):
        rig.advance_to(250_000)
    with pytest.raises(CommandError, match="leg 1 out of range"):
        rig.command_strut(1, 0, 0.0, MODE_FORCE, 0)
    with pytest.raises(CommandError, match="strut 6 out of range"):
        rig.command_strut(0, 6, 0.0, MODE_FORCE, 0)
    with pytest.raises(CommandError, match="mode 2"):
        rig.command_strut(0, 0, 0.0, 2, 0)
    with pytest.raises(PlantError, match="not finite"):
        rig.command_strut(0, 0, float("nan"), MODE_FORCE, 0)


def _drive_both(robot_a, robot_b, rng, p) -> set[int]:
    """The same random commands (forces, brakes, silences longer than the drive time-out) and
    the same irregular advance_to calls on both plants; the drive modes seen after the calls."""
    seen: set[int] = set()
    sub = p.substep_ns
    t = 0
    silence = p.actuator.silence_timeout_ns
    for _ in range(60):
        if rng.random() < 0.8:
            for _ in range(int(rng.integers(1, 14))):
                leg, strut = int(rng.integers(0, robot_a.n_legs)), int(rng.integers(0, 6))
                mode = MODE_FORCE if rng.random() < 0.85 else MODE_BRAKE
                force = float(rng.normal(0.0, 300.0))
                t_apply = t + int(rng.integers(0, 14)) * sub + int(rng.integers(0, 2)) * 7
                for r in (robot_a, robot_b):
                    r.command_strut(leg, strut, force, mode, t_apply)
        t += (int(rng.integers(1, 25)) if rng.random() < 0.9 else silence // sub + 3) * sub
        for r in (robot_a, robot_b):
            r.advance_to(t)
        seen.update(robot_a.actuators.mode.ravel().tolist())
    return seen


@pytest.mark.parametrize("which", ["robot", "rig"])
def test_compiled_substep_loop_is_the_substep_by_substep_loop_bit_for_bit(params, bump, which):
    make = (lambda: make_robot(params, bump, seed=4)) if which == "robot" else (
        lambda: make_rig(params, seed=4))
    fast, ref = make(), make()
    ref.compiled_loop = False  # the reference: one `Mechanism.step` per substep
    if which == "robot":
        for r in (fast, ref):
            r.set_drive_speed(0.5)
    modes = _drive_both(fast, ref, np.random.default_rng(11), params)
    assert fast.t_ns == ref.t_ns
    assert fast.mech._steps > 2 * 256  # the re-orthonormalisation ran inside the loop's runs
    assert (fast.actuators.mode != ref.actuators.mode).sum() == 0
    assert modes == {MODE_BRAKE, MODE_FORCE}
    for name in ("P", "R", "nu", "theta", "tyre_z", "lengths", "rates", "f_strut", "ab"):
        np.testing.assert_array_equal(getattr(fast.mech, name), getattr(ref.mech, name), name)
    for name in ("hold_m", "motor_force_n", "target_n", "last_cmd_ns"):
        np.testing.assert_array_equal(getattr(fast.actuators, name),
                                      getattr(ref.actuators, name), name)
    np.testing.assert_array_equal(fast.strut_sensors.ring, ref.strut_sensors.ring)
    assert fast.strut_sensors.head == ref.strut_sensors.head
    for leg in range(fast.n_legs):
        for a, b in zip(fast.sample_struts(leg), ref.sample_struts(leg), strict=True):
            np.testing.assert_array_equal(a, b)


def _random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


@pytest.mark.parametrize("n_legs", [1, 4])
def test_compiled_snapshot_poses_match_their_numpy_reference(n_legs):
    from plant.ground_truth import poses_into, poses_reference

    rng = np.random.default_rng(21)
    cases = []
    for _ in range(200):  # random states
        cases.append((rng.normal(size=(n_legs + 1, 3)), _random_rotations(rng, n_legs + 1),
                      rng.normal(size=(n_legs, 3))))
    pitch90 = rot_zyx(0.3, np.pi / 2, -0.2)  # gimbal lock: r20 = -1 (and a hair beyond)
    beyond = pitch90.copy()
    beyond[2, 0] = -1.0 - 1e-15
    for r in (np.eye(3), pitch90, beyond, rot_zyx(np.pi, 0.0, -np.pi)):
        cases.append((np.zeros((n_legs + 1, 3)), np.repeat(r[None], n_legs + 1, 0),
                      np.zeros((n_legs, 3))))
        cases.append((rng.normal(size=(n_legs + 1, 3)),
                      np.concatenate([np.repeat(r[None], n_legs, 0), np.eye(3)[None]]),
                      rng.normal(size=(n_legs, 3))))
    for pos, rot, off in cases:
        body, plates = np.empty(6), np.empty((n_legs, 6))
        poses_into(pos, rot, off, body, plates)
        want_body, want_plates = poses_reference(pos, rot, off)
        assert np.all(np.isfinite(body)) and np.all(np.isfinite(plates))
        np.testing.assert_allclose(body, want_body, rtol=0, atol=1e-12)
        np.testing.assert_allclose(plates, want_plates, rtol=0, atol=1e-12)
