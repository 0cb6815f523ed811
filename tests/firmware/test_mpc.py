"""firmware/mpc.py: the condensed QP of Eq. (13), its solution, constraints and fallback."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from firmware.mpc import Mpc, MpcParams
from hal.config import Table, load_toml
from hal.errors import ConfigError

DT = 0.5e-3
WIDE = dict(y_min=(-50.0,) * 6, y_max=(50.0,) * 6)


@dataclass(frozen=True)
class Model:
    Ad: np.ndarray
    Bd: np.ndarray
    cd: np.ndarray


def double_integrator(rng: np.random.Generator, dt: float = DT, mix: float = 0.3) -> Model:
    """Six double integrators (plate-like masses) driven through a random mixing matrix."""
    M = np.eye(6) + mix * rng.standard_normal((6, 6))
    B = np.diag([1 / 6.4] * 3 + [1 / 0.32] * 3) @ M
    Ad = np.eye(12)
    Ad[:6, 6:] = dt * np.eye(6)
    Ad[6:, 6:] += 0.01 * rng.standard_normal((6, 6))  # not a pure integrator: Ad^k matters
    Bd = np.vstack([0.5 * dt * dt * B, dt * B])
    g = np.zeros(6)
    g[2] = -9.81
    cd = np.concatenate([0.5 * dt * dt * g, dt * g]) + 1e-5 * rng.standard_normal(12)
    return Model(Ad, Bd, cd)


def simulate(m: Model, x0, u_prev, dU, n_p):
    """Outputs y_1..y_Np and inputs u_0..u_{Np-1} for increments dU (nc, 6), held after nc."""
    x, u = x0.copy(), u_prev.copy()
    ys, us = [], []
    for i in range(n_p):
        if i < len(dU):
            u = u + dU[i]
        x = m.Ad @ x + m.Bd @ u + m.cd
        ys.append(x[:6].copy())
        us.append(u.copy())
    return np.array(ys), np.array(us)


def eq13_cost(p: MpcParams, m, x0, y_ref, u_prev, dU, sigma) -> float:
    ys, _ = simulate(m, x0, u_prev, dU, p.np)
    e = ys - y_ref
    return float(
        np.sum(e * e * np.array(p.q_diag)) + np.sum(dU * dU * np.array(p.r_diag)) + p.rho * sigma**2
    )


def random_problem(rng, n_p=5):
    x0 = 0.01 * rng.standard_normal(12)
    x0[2] -= 0.976
    y_ref = x0[:6] + 0.005 * rng.standard_normal((n_p, 6))
    u_prev = 50.0 * rng.standard_normal(6)
    return x0, y_ref, u_prev


@pytest.mark.parametrize(("n_p", "n_c"), [(5, 1), (5, 2), (5, 4), (10, 2)])
def test_qp_matrices_equal_brute_force_cost(n_p, n_c):
    rng = np.random.default_rng(n_p * 10 + n_c)
    p = MpcParams(np=n_p, nc=n_c, q_diag=(1e6, 2e6, 3e6, 1e5, 2e5, 3e5),
                  r_diag=(1e-7, 2e-7, 3e-7, 4e-7, 5e-7, 6e-7), rho=1e7)
    mpc = Mpc(p)
    m = double_integrator(rng)
    x0, y_ref, u_prev = random_problem(rng, n_p)
    qp = mpc.build_qp(m, x0, y_ref, u_prev)
    for _ in range(5):
        dU = 80.0 * rng.standard_normal((n_c, 6))
        sigma = abs(rng.standard_normal()) * 1e-3
        z = np.concatenate([dU.ravel(), [sigma]])
        zs = z / qp.scale
        qp_cost = qp.cost_scale * (0.5 * zs @ qp.P @ zs + qp.c @ zs) + qp.const
        assert qp_cost == pytest.approx(eq13_cost(p, m, x0, y_ref, u_prev, dU, sigma), rel=1e-9)
        # output rows: G ζ against the simulated outputs and σ
        ys, _ = simulate(m, x0, u_prev, dU, n_p)
        nr, ny = 6 * (n_c - 1), 6 * n_p
        s_sig = qp.scale[-1]
        g = qp.G @ zs
        up = (ys.ravel() - sigma - np.tile(p.y_max, n_p)) / s_sig
        lo = (ys.ravel() + sigma - np.tile(p.y_min, n_p)) / s_sig
        np.testing.assert_allclose(g[nr : nr + ny] - qp.h_u[nr : nr + ny], up, atol=1e-7)
        np.testing.assert_allclose(g[nr + ny :] - qp.h_l[nr + ny :], lo, atol=1e-7)


def test_unconstrained_solution_matches_closed_form():
    rng = np.random.default_rng(7)
    # limits far from binding (but not absurd: the box scales the QP's variables)
    p = MpcParams(u_min_n=-1e7, u_max_n=1e7, du_min_n=-1e5, du_max_n=1e5, eps_abs=1e-10,
                  r_diag=(1e-6, 2e-6, 1e-6, 3e-6, 1e-6, 1e-6),
                  eps_rel=1e-12, **WIDE)
    mpc = Mpc(p)
    m = double_integrator(rng)
    x0, y_ref, u_prev = random_problem(rng)
    # Θ and the free response by simulation, independent of the module's condensing
    n = 6 * p.nc
    Y0, _ = simulate(m, x0, u_prev, np.zeros((p.nc, 6)), p.np)
    Th = np.empty((6 * p.np, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = 1.0
        Th[:, j] = simulate(m, x0, u_prev, d.reshape(p.nc, 6), p.np)[0].ravel() - Y0.ravel()
    Q = np.diag(np.tile(p.q_diag, p.np))
    R = np.diag(np.tile(p.r_diag, p.nc))
    dU = np.linalg.solve(Th.T @ Q @ Th + R, Th.T @ Q @ (y_ref.ravel() - Y0.ravel()))
    assert np.abs(dU).max() < 0.5 * p.du_max_n
    res = mpc.solve(m, x0, y_ref, u_prev)
    assert res.ok and res.status == "solved" and not res.fallback
    assert mpc.counters["full_qp"] == 0  # no output limit reachable: the lean QP, σ = 0
    np.testing.assert_allclose(res.u, u_prev + dU[:6], rtol=1e-6, atol=1e-6 * np.abs(dU).max())
    assert res.cost == pytest.approx(eq13_cost(p, m, x0, y_ref, u_prev, dU.reshape(p.nc, 6), 0.0),
                                     rel=1e-6)


def test_constraints_hold_in_solution():
    rng = np.random.default_rng(11)
    m = double_integrator(rng)
    x0, _, u_prev = random_problem(rng)
    u_prev = np.clip(u_prev, -60.0, 60.0)
    y_ref = np.tile(x0[:6], (5, 1)) + 0.05  # far away: the inputs saturate
    # X limit just above the current position, so the output limit binds (needs σ > 0 soon)
    y_max = (x0[0] + 1e-6, 50.0, 50.0, 50.0, 50.0, 50.0)
    p = MpcParams(u_min_n=-150.0, u_max_n=150.0, du_min_n=-40.0, du_max_n=30.0,
                  y_min=(-50.0,) * 6, y_max=y_max, rho=1e6)
    mpc = Mpc(p)
    res = mpc.solve(m, x0, y_ref, u_prev)
    assert res.ok and mpc.counters["full_qp"] == 1
    plan = mpc.plan()
    du = np.diff(np.vstack([u_prev, plan]), axis=0)
    tol = 1e-6
    assert np.all(plan <= 150.0 + tol) and np.all(plan >= -150.0 - tol)
    assert np.all(du <= 30.0 + tol) and np.all(du >= -40.0 - tol)
    assert np.any(np.abs(du - 30.0) < 1e-3) or np.any(np.abs(du + 40.0) < 1e-3)  # a bound binds
    ys, _ = simulate(m, x0, u_prev, du, p.np)
    assert np.all(ys[:, 0] <= y_max[0] + res.slack + 1e-7)
    assert res.slack >= 0.0


def test_output_limit_softened_by_slack_when_already_violated():
    rng = np.random.default_rng(12)
    m = double_integrator(rng, mix=0.0)
    x0 = np.zeros(12)
    x0[2] = -0.976
    x0[6] = 2.0  # moving +X at 2 m/s: 5 mm in 2.5 ms, no ±20 N force can stop that
    y_max = (0.001, 50.0, 50.0, 50.0, 50.0, 50.0)
    p = MpcParams(u_min_n=-20.0, u_max_n=20.0, y_min=(-50.0,) * 6, y_max=y_max)
    mpc = Mpc(p)
    res = mpc.solve(m, x0, np.tile(x0[:6], (5, 1)), np.zeros(6))
    assert res.ok, res.status  # feasible thanks to σ (the paper's "infeasible" is a typo)
    ys, _ = simulate(m, x0, np.zeros(6), np.diff(np.vstack([np.zeros(6), mpc.plan()]), axis=0), 5)
    violation = ys[:, 0].max() - y_max[0]
    assert violation > 1e-3
    assert res.slack == pytest.approx(violation, rel=1e-3)


def test_lean_and_full_qp_agree():
    rng = np.random.default_rng(5)
    m = double_integrator(rng)
    x0, y_ref, u_prev = random_problem(rng)
    lean = Mpc(MpcParams(**WIDE))
    r1 = lean.solve(m, x0, y_ref, u_prev)
    # limits just wide enough to make every output "reachable": forces the full QP, same optimum
    full = Mpc(MpcParams(y_min=tuple(x0[:6] - 0.05), y_max=tuple(x0[:6] + 0.05)))
    full._y_half[:] = 0.0  # force the reachability test to choose the full QP
    r2 = full.solve(m, x0, y_ref, u_prev)
    assert lean.counters["full_qp"] == 0 and full.counters["full_qp"] == 1
    np.testing.assert_allclose(r1.u, r2.u, atol=1e-4)
    assert r2.slack == pytest.approx(0.0, abs=1e-6)  # σ to the solver's tolerance: < 1 µm


def test_fallback_on_failed_solve_holds_u_prev_and_counts():
    rng = np.random.default_rng(3)
    m = double_integrator(rng)
    x0, y_ref, u_prev = random_problem(rng)
    mpc = Mpc(MpcParams(max_iter=1))
    res = mpc.solve(m, x0, y_ref, u_prev)
    assert not res.ok and res.fallback and res.status == "max_iter_reached"
    np.testing.assert_array_equal(res.u, np.clip(u_prev, -700.0, 700.0))
    assert mpc.counters["fallbacks"] == 1 and mpc.counters["max_iter_reached"] == 1
    assert mpc.counters["solves"] == 1 and mpc.counters["solved"] == 0


def test_fallback_uses_shifted_plan_after_nan_input():
    rng = np.random.default_rng(4)
    m = double_integrator(rng)
    x0, y_ref, u_prev = random_problem(rng)
    p = MpcParams(np=5, nc=4)
    mpc = Mpc(p)
    ok = mpc.solve(m, x0, y_ref, u_prev)
    assert ok.ok
    plan = mpc.plan()
    bad = x0.copy()
    bad[3] = np.nan
    for k in (1, 2, 3, 3):  # shifted plan, then held at its last input
        res = mpc.solve(m, bad, y_ref, plan[k - 1])
        assert res.fallback and res.status == "invalid_input"
        np.testing.assert_allclose(res.u, plan[k])
    assert mpc.counters["fallbacks"] == 4 and mpc.counters["invalid_input"] == 4
    res = mpc.solve(None, x0, y_ref, u_prev)  # not a model at all
    assert res.fallback and mpc.counters["invalid_input"] == 5


def test_drives_simple_model_to_setpoint():
    rng = np.random.default_rng(9)
    m = double_integrator(rng, mix=0.2)
    m = Model(np.eye(12) + np.pad(DT * np.eye(6), ((0, 6), (6, 0))), m.Bd, m.cd)
    p = MpcParams(r_diag=(1e-8,) * 6)  # stiff: settles to 1e-6 within the loop below
    mpc = Mpc(p)
    x = np.zeros(12)
    x[2] = -0.976
    target = x[:6] + np.array([0.002, -0.001, 0.003, 0.01, -0.01, 0.005])
    u = np.linalg.lstsq(m.Bd[6:], -m.cd[6:], rcond=None)[0]  # gravity hold
    for _ in range(600):
        res = mpc.solve(m, x, np.tile(target, (p.np, 1)), u)
        assert res.ok
        u = res.u
        x = m.Ad @ x + m.Bd @ u + m.cd
    np.testing.assert_allclose(x[:6], target, atol=1e-6)


def _stewart():
    model = pytest.importorskip("firmware.model")
    from firmware.params import load_params

    fp = load_params()
    return model, fp.geometry, fp.plate


def test_real_stewart_model_tracks_setpoint_from_neutral():
    model, geom, plate = _stewart()
    from firmware.dynamics import forward_dynamics, inverse_dynamics
    from firmware.rotation import euler_rate_matrix_inv

    p = MpcParams(r_diag=(1e-8,) * 6)  # stiff: settles to 1e-6 within the loop below
    mpc = Mpc(p)
    q = geom.neutral_pose()
    nu = np.zeros(6)
    u = inverse_dynamics(geom, plate, q, nu, np.zeros(6))
    target = q + np.array([0.005, 0.0, -0.003, 0.0, 0.01, 0.0])
    for _ in range(400):  # 0.2 s at 0.5 ms; the plant is the nonlinear Eq. (10)
        md = model.discretize(model.continuous_model(geom, plate, q, nu), DT)
        res = mpc.solve(md, np.concatenate([q, nu]), np.tile(target, (p.np, 1)), u)
        assert res.ok, res.status
        u = res.u
        for _ in range(4):  # RK-free semi-implicit substeps of the true dynamics
            acc = forward_dynamics(geom, plate, q, nu, u)
            nu = nu + acc * DT / 4
            q = q + np.concatenate([nu[:3], euler_rate_matrix_inv(*q[3:]) @ nu[3:]]) * DT / 4
    np.testing.assert_allclose(q, target, atol=1e-6)
    np.testing.assert_allclose(nu, 0.0, atol=1e-5)
    assert np.all(np.abs(u) <= 700.0)


def test_params_from_packaged_toml_and_refusals(tmp_path):
    from firmware.params import DEFAULT_PATH

    doc = load_toml(DEFAULT_PATH)
    if "mpc" not in doc:
        pytest.skip("[mpc] not yet appended to firmware/params.toml")
    p = MpcParams.from_table(Table(doc["mpc"], "params.toml", "mpc"), force_limit_n=700.0)
    assert (p.np, p.nc, p.u_min_n, p.u_max_n) == (5, 2, -700.0, 700.0)
    bad = dict(doc["mpc"], nc=5)
    with pytest.raises(ConfigError, match=r"params.toml: 'mpc.nc'"):
        MpcParams.from_table(Table(bad, "params.toml", "mpc"), force_limit_n=700.0)
    with pytest.raises(ConfigError, match=r"'mpc.typo' is not a known parameter"):
        MpcParams.from_table(Table(dict(doc["mpc"], typo=1), "params.toml", "mpc"),
                             force_limit_n=700.0)
    with pytest.raises(ConfigError):
        replace(p, du_min_n=1.0)


# -- the twist as a weighted output, and an 18-state model (strut forces as states) --------------
def lagged(m: Model, tau: float = 1.5e-3, dt: float = DT) -> Model:
    """The 12-state model behind a discrete first-order lag per input: 18 states [x, f]."""
    a = math.exp(-dt / tau)
    Ad = np.zeros((18, 18))
    Ad[:12, :12] = m.Ad
    Ad[:12, 12:] = m.Bd  # force of this sample drives the plate (a crude but valid LTI model)
    Ad[12:, 12:] = a * np.eye(6)
    Bd = np.zeros((18, 6))
    Bd[12:] = (1.0 - a) * np.eye(6)
    return Model(Ad, Bd, np.concatenate([m.cd, np.zeros(6)]))


def eq13v_cost(p: MpcParams, m, x0, y_ref, u_prev, dU, sigma) -> float:
    """Eq. (13) with the twist weighted too: y = x[:12], weights q_diag ++ qv_diag."""
    x, u, cost = x0.copy(), u_prev.copy(), 0.0
    w = np.concatenate([p.q_diag, p.qv_diag])
    for i in range(p.np):
        if i < len(dU):
            u = u + dU[i]
        x = m.Ad @ x + m.Bd @ u + m.cd
        e = x[:12] - y_ref[i]
        cost += float(np.sum(w * e * e))
    return cost + float(np.sum(dU * dU * np.array(p.r_diag))) + p.rho * sigma**2


@pytest.mark.parametrize("n_c", [1, 2])
def test_twist_weight_and_18_states_equal_brute_force_cost(n_c):
    rng = np.random.default_rng(40 + n_c)
    p = MpcParams(np=5, nc=n_c, qv_diag=(1e2, 2e2, 3e2, 1e1, 2e1, 3e1), r_diag=(1e-7,) * 6)
    mpc = Mpc(p, nx=18)
    assert mpc.ny == 12
    m = lagged(double_integrator(rng))
    x0 = np.concatenate([random_problem(rng)[0], 40.0 * rng.standard_normal(6)])
    y_ref = np.hstack([x0[:6] + 0.005 * rng.standard_normal((5, 6)),
                       0.1 * rng.standard_normal((5, 6))])
    u_prev = 30.0 * rng.standard_normal(6)
    qp = mpc.build_qp(m, x0, y_ref, u_prev)
    for _ in range(4):
        dU = 80.0 * rng.standard_normal((n_c, 6))
        sigma = abs(rng.standard_normal()) * 1e-3
        zs = np.concatenate([dU.ravel(), [sigma]]) / qp.scale
        got = qp.cost_scale * (0.5 * zs @ qp.P @ zs + qp.c @ zs) + qp.const
        assert got == pytest.approx(eq13v_cost(p, m, x0, y_ref, u_prev, dU, sigma), rel=1e-9)
    res = mpc.solve(m, x0, y_ref, u_prev)
    assert res.ok and mpc.counters["full_qp"] == 0  # twist rows never trigger the full QP
    # a pose-only reference is refused (fallback), not silently padded with zero twists
    assert mpc.solve(m, x0, y_ref[:, :6], u_prev).status == "invalid_input"


def test_twist_rows_never_bind_but_pose_limits_still_do():
    rng = np.random.default_rng(13)
    m = double_integrator(rng)
    x0, _, u_prev = random_problem(rng)
    u_prev = np.clip(u_prev, -60.0, 60.0)
    y_max = (x0[0] + 1e-6, 50.0, 50.0, 50.0, 50.0, 50.0)
    p = MpcParams(u_min_n=-150.0, u_max_n=150.0, y_min=(-50.0,) * 6, y_max=y_max, rho=1e6,
                  qv_diag=(1.0,) * 6)
    mpc = Mpc(p)
    y_ref = np.hstack([np.tile(x0[:6], (5, 1)) + 0.05, np.zeros((5, 6))])
    res = mpc.solve(m, x0, y_ref, u_prev)
    assert res.ok and mpc.counters["full_qp"] == 1
    ys, _ = simulate(m, x0, u_prev, np.diff(np.vstack([u_prev, mpc.plan()]), axis=0), p.np)
    assert np.all(ys[:, 0] <= y_max[0] + res.slack + 1e-7)


def test_lagged_model_beats_force_model_on_a_lagged_plant():
    """With the drives' lag in the plant, the 18-state MPC settles where the 12-state one rings."""
    rng = np.random.default_rng(21)
    base = double_integrator(rng, dt=3e-3, mix=0.2)
    # pure integrators; the drift is exactly held by u_hold (a drift of the position rows alone
    # would need a steady velocity, which the twist weight trades against the pose)
    u_hold = np.linalg.solve(base.Bd[6:], -base.cd[6:])
    base = Model(np.eye(12) + np.pad(3e-3 * np.eye(6), ((0, 6), (6, 0))), base.Bd,
                 -(base.Bd @ u_hold))
    plant = lagged(base, dt=3e-3)
    target = np.array([0.002, -0.001, -0.973, 0.01, -0.01, 0.005])
    p = MpcParams(qv_diag=(1e2,) * 3 + (1e1,) * 3, r_diag=(1e-5,) * 6)
    ref = np.hstack([np.tile(target, (p.np, 1)), np.zeros((p.np, 6))])

    def run(mpc, nx):
        x = np.concatenate([np.zeros(12), u_hold])
        x[2] = -0.976
        u = u_hold.copy()
        du = []
        for _ in range(600):
            u_new = mpc.solve(plant if nx == 18 else base, x[:nx], ref, u).u
            du.append(np.abs(u_new - u).max())
            u = u_new
            x = plant.Ad @ x + plant.Bd @ u + plant.cd
        return x, np.array(du)

    x18, du18 = run(Mpc(p, nx=18), 18)
    np.testing.assert_allclose(x18[:6], target, atol=1e-6)
    assert du18[-50:].max() < 1e-3
    x12, du12 = run(Mpc(p), 12)
    assert du12[-50:].max() > 100.0  # forces that cannot jump, commanded as if they could: rings
    assert np.abs(x12[:6] - target).max() > 1e-3


# -- firmware/model.py: the drives' lag in the prediction model, exact dead-time propagation ------
def test_lag_model_structure_and_its_exact_hold():
    model, geom, plate = _stewart()
    q = geom.neutral_pose() + np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.03])
    nu = np.array([0.1, -0.2, 0.1, 0.5, -0.3, 0.4])
    base = model.continuous_model(geom, plate, q, nu)
    lag = model.with_actuator_lag(base, 1.5e-3, offset_n=10.0)
    assert lag.A.shape == (18, 18) and lag.B.shape == (18, 6)
    u = np.array([30.0, -20.0, 10.0, 5.0, -15.0, 25.0])
    f = np.array([-5.0, 4.0, 3.0, -2.0, 1.0, 0.0])
    x = np.concatenate([q, nu, f])
    xd = lag.A @ x + lag.B @ u + lag.c
    np.testing.assert_allclose(xd[:12], base.A @ x[:12] + base.B @ f + base.c)  # f drives it
    np.testing.assert_allclose(xd[12:], (u - 10.0 - f) / 1.5e-3)  # settles at u - offset
    for dt in (0.25e-3, 1.9e-3, 3e-3):
        d = model.discretize(lag, dt)
        a = np.exp(-dt / 1.5e-3)  # the lag block of the hold is exact
        np.testing.assert_allclose(d.Ad[12:, 12:], a * np.eye(6), rtol=1e-12)
        np.testing.assert_allclose(d.Bd[12:], (1.0 - a) * np.eye(6), rtol=1e-12)
        np.testing.assert_allclose(d.cd[12:], -(1.0 - a) * 10.0, rtol=1e-12)
    with pytest.raises(ValueError):
        model.with_actuator_lag(base, 0.0)
    with pytest.raises(ValueError):
        model.discretize_with_delay(lag, 3e-3, -1e-3)


@pytest.mark.parametrize("delay", [0.0, 1.5e-3, 1.875e-3, 1.9e-3, 4.5e-3])
def test_discretize_with_delay_equals_two_exact_holds(delay):
    model, geom, plate = _stewart()
    q = geom.neutral_pose() + np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.03])
    nu = np.array([0.1, -0.2, 0.1, 0.5, -0.3, 0.4])
    lag = model.with_actuator_lag(model.continuous_model(geom, plate, q, nu), 1.5e-3, 10.0)
    per, dead = model.discretize_with_delay(lag, 3e-3, delay)  # split, powers or two expms
    ref_t, ref_d = model.discretize(lag, 3e-3), (model.discretize(lag, delay) if delay else None)
    for a, b in ((per.Ad, ref_t.Ad), (per.Bd, ref_t.Bd), (per.cd, ref_t.cd)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
    if ref_d is None:
        np.testing.assert_array_equal(dead.Ad, np.eye(18))
        assert not dead.Bd.any() and not dead.cd.any()
    else:
        for a, b in ((dead.Ad, ref_d.Ad), (dead.Bd, ref_d.Bd), (dead.cd, ref_d.cd)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
