"""firmware/kernels/model.py (structured exact ZOH) against firmware/model.py (general expm).

Tolerance: 1e-11 relative to each matrix's largest entry, and 1e-9 relative entry by entry for
entries above 1e-9 of it — over random poses, twists, wrenches, periods and drive lags, both
branches of φ (k h ≤ 8 and > 8), with and without the lag model.
"""

import math
from fractions import Fraction

import numpy as np
import pytest

from firmware.dynamics import GRAVITY_A
from firmware.kernels import model as km
from firmware.model import (
    BaseBody,
    continuous_model,
    discretize,
    discretize_with_delay,
    with_actuator_lag,
)
from firmware.params import load_params


def _kernel(g, plate, q, nu, w, h, tau=None, f0=0.0):
    J, Ti, W, K, gg = (np.zeros((6, 6)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((6, 6)),
                       np.zeros(6))
    ok = km.linearise_into(np.array(g.base_cols), np.array(g.plate_cols), plate.mass_kg,
                           np.array(plate.inertia), np.array(plate.inertia_inv),
                           np.asarray(q, float), np.asarray(nu, float), np.asarray(w, float),
                           np.array(GRAVITY_A), J, Ti, W, K, gg, np.zeros((8, 6, 6)))
    if not ok:
        return None
    nx = 12 if tau is None else 18
    Ad, Bd, cd = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx)
    km.discretise_into(Ti, W, K, gg, 0.0 if tau is None else 1.0 / tau, f0, h, Ad, Bd, cd,
                       np.zeros((12, 3, 6)), np.zeros(km.MAX_TERMS + 3))
    return Ad, Bd, cd


def _reference(g, plate, q, nu, w, h, tau=None, f0=0.0):
    m = continuous_model(g, plate, q, nu, wrench_ext=w)
    if tau is not None:
        m = with_actuator_lag(m, tau, f0)
    d = discretize(m, h)
    return d.Ad, d.Bd, d.cd


def _close(a, b):
    scale = max(np.abs(b).max(), 1e-300)
    assert np.abs(a - b).max() <= 1e-11 * scale
    big = np.abs(b) > 1e-9 * scale
    assert np.all(np.abs(a - b)[big] <= 1e-9 * np.abs(b)[big])
    assert np.all(a[~big] == pytest.approx(b[~big], abs=1e-11 * scale))


@pytest.mark.parametrize("lag", [True, False])
def test_the_hold_matches_the_general_exponential_on_random_inputs(lag):
    p = load_params()
    g, plate = p.geometry, p.plate
    rng = np.random.default_rng(5 if lag else 6)
    for _ in range(150):
        q = g.neutral_pose() + rng.normal(0, [0.05, 0.05, 0.05, 0.2, 0.2, 0.5])
        nu = rng.normal(0, [0.5, 0.5, 0.5, 3.0, 3.0, 3.0])
        w = rng.normal(0, [50, 50, 500, 20, 20, 20])
        h = rng.uniform(1e-4, 6e-3)
        tau = rng.uniform(1e-4, 5e-3) if lag else None  # k h from 0.02 to 60: both φ branches
        f0 = rng.uniform(0, 50)
        for a, b in zip(_kernel(g, plate, q, nu, w, h, tau, f0),
                        _reference(g, plate, q, nu, w, h, tau, f0), strict=True):
            _close(a, b)


@pytest.mark.parametrize("case", ["still", "zero_period", "fast_spin", "short_lag"])
def test_edge_inputs(case):
    p = load_params()
    g, plate = p.geometry, p.plate
    q, nu, w = g.neutral_pose(), np.zeros(6), np.zeros(6)
    h, tau = 3e-3, 1.5e-3
    if case == "fast_spin":  # |W| h ~ 0.5: many series terms
        nu = np.array([0.0, 0.0, 0.0, 40.0, -60.0, 80.0])
    elif case == "short_lag":  # k h = 300: the recurrence branch of φ
        tau = 1e-5
    got = _kernel(g, plate, q, nu, w, 0.0 if case == "zero_period" else h, tau, 10.0)
    if case == "zero_period":  # the hold over no time is the identity
        Ad, Bd, cd = got
        assert np.array_equal(Ad, np.eye(18)) and not Bd.any() and not cd.any()
        return
    for a, b in zip(got, _reference(g, plate, q, nu, w, h, tau, 10.0), strict=True):
        _close(a, b)


def test_gimbal_lock_is_refused():
    p = load_params()
    q = p.geometry.neutral_pose()
    q[4] = math.pi / 2
    assert _kernel(p.geometry, p.plate, q, np.zeros(6), np.zeros(6), 3e-3, 1.5e-3) is None


def test_phi_functions_match_their_series_definition_on_both_branches():
    for z in (-0.3, -2.0, -7.9, -8.1, -30.0):
        phi = np.zeros(8)
        km.phi_into(z, phi)
        for j in range(8):
            zf = Fraction(z)
            exact = float(sum(zf**i / math.factorial(i + j) for i in range(200)))
            assert phi[j] == pytest.approx(exact, rel=1e-10, abs=1e-300)


@pytest.mark.parametrize("lag", [True, False])
def test_the_leg_model_with_the_body_share_matches_the_reference(lag):
    # leg_model_into (linearise, the body's share, both holds, x0 over the dead time) against
    # continuous_model(body=...) + with_actuator_lag + discretize_with_delay
    p = load_params()
    g, plate = p.geometry, p.plate
    rng = np.random.default_rng(11)
    nx = 18 if lag else 12
    tau, f0, h, delay = 1.5e-3, 10.0, 3e-3, 1.5e-3
    for share in (0.0, 1.0, 2.5):
        body = BaseBody(227.1, (14.43, 29.57, 39.37), -0.175, share)
        consts = np.array([plate.mass_kg, *GRAVITY_A, 1.0 / tau if lag else 0.0,
                           f0 if lag else 0.0, h, delay, *body.consts()])
        for _ in range(20):
            q = g.neutral_pose() + rng.normal(0, [0.03, 0.03, 0.03, 0.1, 0.1, 0.2])
            nu = rng.normal(0, [0.3, 0.3, 0.3, 2.0, 2.0, 2.0])
            w = rng.normal(0, [50, 50, 500, 20, 20, 20])
            fm = rng.normal(-100, 60, 6)
            u_prev = rng.normal(-100, 60, 6)
            J = np.zeros((6, 6))
            Ad, Bd, cd, x0 = np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx), np.zeros(nx)
            assert km.leg_model_into(np.array(g.base_cols), np.array(g.plate_cols),
                                     np.array(plate.inertia), np.array(plate.inertia_inv),
                                     consts, q, nu, w, fm, u_prev, J, Ad, Bd, cd, x0,
                                     np.zeros(km.LEG_WS))
            m = continuous_model(g, plate, q, nu, wrench_ext=w, body=body, strut_forces=fm)
            x = np.concatenate([q, nu])
            if lag:
                m = with_actuator_lag(m, tau, f0)
                x = np.concatenate([x, fm])
            d, dd = discretize_with_delay(m, h, delay)
            for a, b in ((Ad, d.Ad), (Bd, d.Bd), (cd, d.cd)):
                _close(a, b)
            np.testing.assert_allclose(x0, dd.Ad @ x + dd.Bd @ u_prev + dd.cd, rtol=1e-10,
                                       atol=1e-12)
