"""plant/contact.py: pymunk contact geometry, its exact fast path, and the compliant force law."""

from __future__ import annotations

import numpy as np
import pytest

from plant import contact as ct
from plant.terrain import load_terrain

BUMP_CSV = (
    "x_m,z_left_m,z_right_m\n"
    + "".join(
        f"{1.0 + 0.4 * u:.4f},{0.025 * (1 - np.cos(2 * np.pi * u)):.6f},0.0\n"
        for u in np.linspace(0, 1, 41)
    )
    + "3.0,0.0,0.0\n4.0,0.3,0.0\n6.0,0.3,0.0\n"
)


@pytest.fixture()
def terrain(tmp_path):
    f = tmp_path / "bump.csv"
    f.write_text(BUMP_CSV)
    return load_terrain(str(f))


def test_fast_path_agrees_with_pymunk(terrain):
    r = 0.127
    wc = ct.WheelContacts(terrain, [0], r)
    rng = np.random.default_rng(3)
    xs = rng.uniform(-1.0, 7.0, 600)
    zs = terrain.height(xs, 0) + r + rng.uniform(-0.01, 0.004, xs.size)
    for x, z in zip(xs, zs, strict=True):
        d, n = wc.query(np.array([x]), np.array([z]))
        d_ref, n_ref = wc.query_pymunk(0, x, z)
        assert d[0] == pytest.approx(d_ref, abs=1e-9)
        if d_ref > 0:
            np.testing.assert_allclose(n[0], n_ref, atol=1e-9)
    fast_share = 1 - (wc.pymunk_queries - xs.size) / xs.size
    assert 0.3 < fast_share < 0.95  # both paths were exercised


def test_normal_on_a_ramp_tilts_back_and_depth_is_geometric(terrain):
    wc = ct.WheelContacts(terrain, [0], 0.127)
    slope = 0.3 / 1.0  # the 3.0 -> 4.0 m ramp
    nx, nz = -slope / np.hypot(1, slope), 1 / np.hypot(1, slope)
    x = 3.5
    h_line = 0.127 - 0.002  # centre 2 mm closer to the ramp's line than the radius
    cx, cz = x + nx * h_line, terrain.height(x, 0) + nz * h_line
    d, n = wc.query(np.array([cx]), np.array([cz]))
    assert d[0] == pytest.approx(0.002, abs=1e-9)
    np.testing.assert_allclose(n[0], [nx, nz], atol=1e-9)


def test_force_law(params):
    cp = params.contact
    k, c = cp.tire_stiffness, cp.tire_damping
    assert ct.normal_force(0.0, 0.0, cp) == 0.0
    assert ct.normal_force(-0.001, -5.0, cp) == 0.0  # out of contact
    assert ct.normal_force(0.003, 0.0, cp) == pytest.approx(k * 0.003)
    assert ct.normal_force(0.003, 0.1, cp) == pytest.approx(k * 0.003 + c * 0.1)
    assert ct.normal_force(0.003, -10.0, cp) == 0.0  # separating fast: the ground never pulls
    c_r = ct.rolling_coefficient(600.0, 0.5, cp)
    assert c_r * 0.5 == pytest.approx(cp.rolling_resistance_coeff * 600.0, rel=1e-3)
    w, dt = params.wheel, 2.5e-4
    lim, kp = w.wheel_torque_limit_nm, w.speed_gain_nm_s_per_rad
    ki = w.speed_integral_gain_nm_per_rad
    assert ct.drive_torque(10.0, 0.0, 0.0, dt, w) == (lim, 0.0)  # clipped: no integration
    tau, i_next = ct.drive_torque(10.0, 9.9, 0.0, dt, w)
    assert tau == pytest.approx(kp * 0.1) and i_next == pytest.approx(ki * 0.1 * dt)
    assert ct.drive_torque(10.0, 9.9, 5.0, dt, w)[0] == pytest.approx(kp * 0.1 + 5.0)
    assert ct.drive_torque(0.0, 30.0, 0.0, dt, w) == (-lim, 0.0)
    # at the limit with a negative error (overspeed): within the limit, the integrator unwinds
    tau, i_next = ct.drive_torque(0.0, 1.0, lim, dt, w)
    assert tau == lim - kp and i_next == pytest.approx(lim - ki * dt)
    assert ct.drive_torque(1.0, 0.0, lim, dt, w) == (lim, lim)  # clipped: held, not wound up
    assert ct.drive_torque(0.0, 1e-3, -lim, dt, w)[1] == -lim  # never beyond the limit


def test_wheel_pushed_over_a_bump_rises_by_its_height_and_is_pushed_back(terrain, params):
    """Wheel centre pushed at 0.5 m/s, free to rise under 65 kg of load, frictionless tyre."""
    cp, r, m, g, dt = params.contact, 0.127, 65.0, 9.81, 2.5e-4
    wc = ct.WheelContacts(terrain, [0], r)
    x, v = 0.5, 0.5
    z = r - m * g / cp.tire_stiffness
    vz = 0.0
    log = []
    for _ in range(int(1.6 / dt)):
        d, n = wc.query(np.array([x]), np.array([z]))
        fn = ct.normal_force(d[0], -vz * n[0, 1], cp)
        vz += dt * (fn * n[0, 1] / m - g)
        z += dt * vz
        x += dt * v
        log.append((x, z, fn * n[0, 0]))
    xs, zs, fx = np.array(log).T
    z0 = r - m * g / cp.tire_stiffness
    assert zs.max() - z0 == pytest.approx(0.05, abs=0.004)
    rising = (xs > 1.0 - 0.05) & (xs < 1.2 - 0.05)  # contact point leads the centre on the way up
    falling = (xs > 1.25) & (xs < 1.35)
    assert fx[rising].mean() < -0.05 * m * g
    assert fx[rising].max() <= 1e-6
    assert fx[falling].mean() > 0.0
    flat = xs < 0.8
    np.testing.assert_allclose(fx[flat], 0.0, atol=1e-6)


def test_speed_loop_recovers_from_a_stall_without_winding_up(params):
    """A loaded wheel (its share of the robot on its inertia) held at standstill by an obstacle
    for 1 s at a 0.5 m/s setpoint, then released: the torque was at its limit (the stall pushes
    as hard as the drive can), the integrator did not wind up on the held error, and the speed
    comes back with a PI's overshoot (20 %; an integrator only clamped at the limit: 83 %, an
    unclamped one 140 %)."""
    w, dt = params.wheel, 2.5e-4
    j = w.inertia_kgm2 + 252.8 / 4 * w.radius_m**2  # wheel + its share of the body, kg m^2
    load = 8.0  # N m: soft ground's rolling resistance
    w_ref = 0.5 / w.radius_m
    omega, integral, taus, speeds = 0.0, 0.0, [], []
    for k in range(round(4.0 / dt)):
        tau, integral = ct.drive_torque(w_ref, omega, integral, dt, w)
        if k * dt < 1.0:
            omega = 0.0  # stalled against the obstacle
        else:
            omega += dt * (tau - load) / j
        taus.append(tau)
        speeds.append(omega)
    assert taus[round(0.9 / dt)] == w.wheel_torque_limit_nm  # the stall pushes at the limit
    after = np.array(speeds[round(1.0 / dt):])
    assert (after.max() - w_ref) / w_ref < 0.3, after.max() / w_ref
    assert after[-1] == pytest.approx(w_ref, rel=1e-3)  # and holds it under the load
    assert integral == pytest.approx(load, rel=1e-3)
