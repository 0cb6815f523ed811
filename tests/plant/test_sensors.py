"""plant/sensors.py: encoder resolution and drive-style velocity, load-cell bias/noise, IMU."""

from __future__ import annotations

import numpy as np

from plant.actuator import MODE_FORCE
from plant.params import load_robot
from plant.robot import make_rig, make_robot
from plant.sensors import NORMAL_BLOCK, Imu, StrutSensors
from plant.terrain import load_terrain


def test_encoder_quantises_and_differences_over_the_window(params):
    p = params.sensors
    sensors = StrutSensors(p, 250_000, np.random.default_rng(0), np.full((1, 6), 1.0))
    assert sensors.window == 4  # 1 ms at 250 us
    true = 1.0
    for _ in range(10):  # moving at 0.1 m/s
        true += 0.1 * 250e-6
        sensors.push(np.full((1, 6), true))
    lengths, vel, _ = sensors.sample(0, np.full(6, true + 3e-7), np.zeros(6))
    np.testing.assert_allclose(
        lengths / p.encoder_resolution_m, np.round(lengths / p.encoder_resolution_m), atol=1e-6
    )
    assert abs(lengths[0] - (true + 3e-7)) <= 0.5 * p.encoder_resolution_m + 1e-12
    np.testing.assert_allclose(vel, 0.1, atol=2 * p.encoder_resolution_m / 1e-3)


def test_encoder_is_the_round_formula_bit_for_bit_and_returns_fresh_arrays(params):
    """lengths = round(L / res) * res (ties to even), vel = (q_now - q_then) / window; what one
    call returns is not overwritten by the next (the sensor reuses a scratch row)."""
    p = params.sensors
    res = p.encoder_resolution_m
    rng = np.random.default_rng(3)
    start = 1.0 + rng.uniform(-0.01, 0.01, (2, 6))
    sensors = StrutSensors(p, 250_000, np.random.default_rng(0), start)
    hist = [start.copy()]
    for _ in range(7):
        hist.append(hist[-1] + rng.uniform(-1e-5, 1e-5, (2, 6)))
        sensors.push(hist[-1])
    now = hist[-1].copy()
    now[1, :3] = (np.arange(3) + 0.5 + 812_000) * res  # exact ties: to even, as np.round
    then = hist[-1 - sensors.window]
    first = sensors.sample(0, now[0], np.zeros(6))
    kept = [a.copy() for a in first]
    got = sensors.sample(1, now[1], np.zeros(6))
    for leg, (lengths, vel) in enumerate(((first[0], first[1]), got[:2])):
        q_now = np.round(now[leg] / res) * res
        q_then = np.round(then[leg] / res) * res
        assert lengths.tobytes() == q_now.tobytes()
        assert vel.tobytes() == ((q_now - q_then) / sensors.window_s).tobytes()
    for a, b in zip(first, kept, strict=True):
        assert a.tobytes() == b.tobytes()


def test_imu_sample_is_rate_plus_bias_plus_sigma_noise_bit_for_bit(params):
    """gyro = omega + b_g + sigma_g n[:3], accel = f + b_a + sigma_a n[3:], exactly, with n the
    generator's next six normals (the two sensors are computed as one vector)."""
    imu = Imu(params.sensors, np.random.default_rng(5))
    twin = np.random.default_rng(5)
    twin.uniform(size=6)  # the biases' draws
    rng = np.random.default_rng(9)
    for _ in range(2 * NORMAL_BLOCK + 7):  # across the blocks of normals drawn at once
        omega, force = rng.normal(size=3), rng.normal(0.0, 10.0, 3)
        gyro, accel = imu.sample(omega, force)
        n = twin.standard_normal(6)
        assert gyro.tobytes() == (omega + imu.gyro_bias + imu.gyro_sigma * n[:3]).tobytes()
        assert accel.tobytes() == (force + imu.accel_bias + imu.accel_sigma * n[3:]).tobytes()


def test_load_cells_have_bounded_bias_and_the_stated_noise(params):
    p = params.sensors
    sensors = StrutSensors(p, 250_000, np.random.default_rng(1), np.ones((4, 6)))
    assert np.abs(sensors.bias_n).max() <= p.load_cell_bias_n
    samples = np.array([sensors.sample(2, np.ones(6), np.full(6, 100.0))[2] for _ in range(4000)])
    np.testing.assert_allclose(samples.mean(axis=0), 100.0 + sensors.bias_n[2], atol=0.2)
    np.testing.assert_allclose(samples.std(axis=0), p.load_cell_noise_n, rtol=0.1)


def test_imu_at_rest_reads_minus_gravity_in_the_body_frame_plus_bias(params):
    robot = make_robot(params, load_terrain("flat"), seed=3)
    robot.advance_to(3_000_000)
    readings = [robot.sample_imu() for _ in range(3000)]
    gyro = np.array([r[0] for r in readings])
    accel = np.array([r[1] for r in readings])
    imu: Imu = robot.imu
    np.testing.assert_allclose(
        gyro.mean(0), imu.gyro_bias, atol=3 * imu.gyro_sigma / np.sqrt(3000) + 1e-9
    )
    np.testing.assert_allclose(
        accel.mean(0), np.array([0, 0, params.gravity_mps2]) + imu.accel_bias, atol=1e-3
    )
    np.testing.assert_allclose(
        accel.std(0), params.sensors.accel_noise_density * np.sqrt(500), rtol=0.1
    )
    assert robot.imu_period_ns == 1_000_000


def test_each_source_has_its_own_stream():
    """Reading the IMU does not change the load-cell noise that follows (separate generators)."""
    p = load_robot()
    a = make_robot(p, load_terrain("flat"), seed=9)
    b = make_robot(p, load_terrain("flat"), seed=9)
    for _ in range(5):
        b.sample_imu()
    np.testing.assert_array_equal(a.sample_struts(1)[2], b.sample_struts(1)[2])


def test_rig_sensors_follow_a_moving_strut(frictionless):
    rig = make_rig(frictionless, seed=0)
    for k in range(4):
        for i in range(6):
            rig.command_strut(0, i, 0.0, MODE_FORCE, k * 3_000_000)
        rig.advance_to((k + 1) * 3_000_000)
    lengths, vel, forces = rig.sample_struts(0)
    gt = rig.ground_truth()
    np.testing.assert_allclose(lengths, gt.strut_lengths[0], atol=0.5e-6 + 1e-12)
    # falling freely: strut rate = g t projected on the strut, from a 1 ms position difference, i.e.
    # the rate ~0.5 ms ago (0.375 ms with symplectic Euler's positions leading by one substep)
    s_z = 0.976 / gt.strut_lengths[0]
    t_mid = gt.t_ns * 1e-9 - 0.375e-3
    np.testing.assert_allclose(vel, frictionless.gravity_mps2 * t_mid * s_z, rtol=0.01)
    assert (
        np.abs(forces).max()
        < 6 * frictionless.sensors.load_cell_noise_n + frictionless.sensors.load_cell_bias_n
    )


def test_compiled_strut_sample_is_the_reference_bit_for_bit(params):
    """`strut_sample_into` against `sample_reference` on seeded histories, exact ties, a window
    reaching back before the first push, forces of every size; same draws from the generator."""
    p = params.sensors
    res = p.encoder_resolution_m
    rng = np.random.default_rng(21)
    start = 1.0 + rng.uniform(-0.05, 0.05, (4, 6))
    pair = [StrutSensors(p, 250_000, np.random.default_rng(9), start, compiled=c)
            for c in (True, False)]
    assert pair[0].compiled and not pair[1].compiled
    for step in range(80):  # 320 samples: across a block of normals
        lengths = start + rng.uniform(-1e-3, 1e-3, (4, 6))
        if step % 7 == 3:
            lengths[step % 4, :3] = (np.arange(3) + 0.5 + 812_000) * res  # ties: to even
        forces = rng.choice([0.0, -0.0, 1e-9, 2e3, -7e2]) * rng.uniform(-1, 1, (4, 6))
        for s in pair:
            if step % 3:  # some samples before any push of this step, some after
                s.push(lengths)
        for leg in range(4):
            got, ref = (s.sample(leg, lengths[leg], forces[leg]) for s in pair)
            for a, b in zip(got, ref, strict=True):
                assert a.tobytes() == b.tobytes()
            assert got[0] is not ref[0]
    assert pair[0].rng.standard_normal() == pair[1].rng.standard_normal()


def test_compiled_imu_sample_is_the_reference_bit_for_bit(params):
    """`imu_sample_into` against `Imu.sample_reference` on seeded rates and forces of every
    size, signed zeros and non-finite inputs; same draws from the generator."""
    pair = [Imu(params.sensors, np.random.default_rng(4), compiled=c) for c in (True, False)]
    rng = np.random.default_rng(8)
    edge = [np.zeros(3), np.full(3, -0.0), np.array([np.inf, -np.inf, np.nan]),
            np.array([1e300, -1e-300, 5e-324])]
    for step in range(NORMAL_BLOCK + 40):
        omega = rng.normal(size=3) * rng.choice([1e-9, 1.0, 1e3])
        force = edge[step % 4] if step % 5 == 0 else rng.normal(0.0, 10.0, 3)
        got, ref = (s.sample(omega, force) for s in pair)
        for a, b in zip(got, ref, strict=True):
            assert a.tobytes() == b.tobytes()
    assert pair[0].rng.standard_normal() == pair[1].rng.standard_normal()


def test_a_sensor_draws_its_normals_as_one_call_per_sample_would():
    """The blocks of normals are the generator's stream in order: sample k's noise is the k-th
    `standard_normal(6)` of a twin generator, across block boundaries."""
    params = load_robot()
    sensors = StrutSensors(params.sensors, 250_000, np.random.default_rng(2), np.ones((4, 6)))
    twin = np.random.default_rng(2)
    bias = twin.uniform(-params.sensors.load_cell_bias_n, params.sensors.load_cell_bias_n, (4, 6))
    for k in range(2 * NORMAL_BLOCK + 3):
        f = sensors.sample(k % 4, np.ones(6), np.zeros(6))[2]
        want = (0.0 + bias[k % 4]) + params.sensors.load_cell_noise_n * twin.standard_normal(6)
        assert f.tobytes() == want.tobytes()


def test_the_world_frame_imu_sample_is_the_rotated_sample_bit_for_bit(params):
    """`Imu.sample_world(R, w, a, g)` (rotation in the kernel) against `sample(R.T @ w, R.T @
    (a - g))` with numpy's matmul, on seeded rotations, rates of every size and signed zeros."""
    pair = [Imu(params.sensors, np.random.default_rng(6)) for _ in range(2)]
    rng = np.random.default_rng(12)
    g = np.array([0.0, 0.0, -params.gravity_mps2])
    for step in range(NORMAL_BLOCK + 30):
        rot = np.ascontiguousarray(np.linalg.qr(rng.normal(size=(3, 3)))[0])
        if step % 9 == 0:
            rot = np.eye(3) if step % 2 else -np.eye(3)
        omega = rng.normal(size=3) * rng.choice([0.0, 1e-9, 1.0, 1e3])
        accel = np.full(3, -0.0) if step % 11 == 0 else rng.normal(0.0, 30.0, 3)
        got = pair[0].sample_world(rot, omega, accel, g)
        ref = pair[1].sample(rot.T @ omega, rot.T @ (accel - g))
        for a, b in zip(got, ref, strict=True):
            assert a.tobytes() == b.tobytes()
