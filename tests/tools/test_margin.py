"""The loop-gain identification: estimator on a known loop, margins of a known transfer function,
the frame rewrite at the drives' input, and `wheelleg margin` on a short run."""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest

from hal.codec import load_protocol
from tools.analysis.excite import Channel, LoopExcitation
from tools.analysis.loop_margin import (
    design_multisine,
    frequency_response,
    margins,
    unexcited_peak,
)

FS = 1.0 / 0.003


def _integrator_delay(K: float, d: int, w: np.ndarray) -> np.ndarray:
    """L(z) = K T z^-d / (1 - z^-1) at z = e^{jωT}."""
    z = np.exp(1j * w / FS)
    return K / FS * z ** (-d) / (1 - 1 / z)


def _closed_loop(K: float, d: int, dist: np.ndarray, noise: np.ndarray):
    """u = -L e + n, e = u + dist, L = K T z^-d/(1 - z^-1): returns (u, e)."""
    n = len(dist)
    y = np.zeros(n)
    e = np.zeros(n)
    u = np.zeros(n)
    for k in range(n):
        y[k] = (y[k - 1] if k else 0.0) + (K / FS * e[k - d] if k >= d else 0.0)
        u[k] = -y[k] + noise[k]
        e[k] = u[k] + dist[k]
    return u, e


def test_estimator_recovers_a_known_loop_within_5_percent():
    K, d = 2 * np.pi * 20.0, 2  # crossover ~20 Hz, two samples of dead time
    sig = design_multisine(1, 400, FS, 5.0, 120.0, [10.0], 40, seed=3)
    n_per = 5
    dist = np.array([sig.value(0, k) for k in range(400 * n_per)])
    noise = np.random.default_rng(0).normal(0.0, 0.2, len(dist))  # 2 % of the excitation rms
    u, e = _closed_loop(K, d, dist, noise)
    L, rel = frequency_response(u, e, 400, sig.lines[0])
    true = _integrator_delay(K, d, 2 * np.pi * sig.freqs_hz(0))
    err = np.abs(L / true - 1)
    assert err.max() < 0.05, err.max()
    assert np.all(err < 4 * rel + 1e-3)  # the stated standard error covers the actual error


def test_estimator_sees_a_different_loop():
    sig = design_multisine(1, 400, FS, 5.0, 120.0, [10.0], 40, seed=3)
    dist = np.array([sig.value(0, k) for k in range(1600)])
    u, e = _closed_loop(2 * np.pi * 20.0, 3, dist, np.zeros(len(dist)))
    L, _ = frequency_response(u, e, 400, sig.lines[0])
    wrong = _integrator_delay(2 * np.pi * 20.0, 2, 2 * np.pi * sig.freqs_hz(0))
    assert np.abs(L / wrong - 1).max() > 0.2


def test_a_self_sustained_line_is_flagged_and_a_clean_run_is_not():
    sig = design_multisine(1, 400, FS, 5.0, 120.0, [10.0], 40, seed=3)
    dist = np.array([sig.value(0, k) for k in range(1600)])
    u, e = _closed_loop(2 * np.pi * 20.0, 2, dist, np.zeros(len(dist)))
    _b, ratio = unexcited_peak(u, e, 400, sig.lines[0], sig.lines[0])
    assert ratio < 0.1
    free = sorted(set(range(10, 140)) - set(sig.lines[0]))[20]  # a bin nobody excites
    cyc = 30.0 * np.cos(2 * np.pi * free * np.arange(1600) / 400)
    b, ratio = unexcited_peak(u + cyc, e + cyc, 400, sig.lines[0], sig.lines[0])
    assert b == free and ratio > 1.0


def test_margins_of_integrator_with_dead_time():
    # L(s) = K e^{-sτ}/s: |L| = 1 at ω = K, PM = 90° - Kτ; ∠L = -180° at ω = π/(2τ), GM = ω/K
    K, tau = 2 * np.pi * 10.0, 0.005
    f = np.geomspace(1.0, 200.0, 400)
    w = 2 * np.pi * f
    m = margins(f, K * np.exp(-1j * w * tau) / (1j * w))
    assert m.gain_crossovers_hz == pytest.approx([10.0], rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(K * tau), abs=0.1)
    w180 = np.pi / (2 * tau)
    assert m.phase_crossovers_hz[0] == pytest.approx(w180 / (2 * np.pi), rel=1e-3)
    assert m.gain_margins_db[0] == pytest.approx(20 * math.log10(w180 / K), abs=0.05)
    assert m.modulus_margin < 1.0


def test_no_usable_line_gives_no_margins():
    m = margins(np.array([]), np.array([], dtype=complex))
    assert m.phase_margin_deg is None and m.gain_margin_db is None and math.isnan(m.modulus_margin)


def test_multisine_channels_on_disjoint_lines():
    sig = design_multisine(4, 400, FS, 5.0, 120.0, [1.0] * 4, 20, seed=1)
    all_lines = [b for ln in sig.lines for b in ln]
    assert len(all_lines) == len(set(all_lines))
    x = np.array([sig.value(2, k) for k in range(400)])
    assert np.sqrt(np.mean(x ** 2)) == pytest.approx(1.0, rel=1e-6)
    spec = np.abs(np.fft.rfft(x))
    assert set(np.flatnonzero(spec > 1e-6 * spec.max())) == set(sig.lines[2])


def test_rpdo_frames_carry_u_plus_d_and_a_valid_crc():
    proto = load_protocol()
    sig = design_multisine(1, 64, FS, 5.0, 120.0, [20.0], 10, seed=2)
    period = 3_000_000
    exc = LoopExcitation(proto, 1, 80, period, [Channel(0, 1)], sig, start_tick=10)
    from tools.analysis.margin_report import plan_run

    geom = plan_run("speed-bumps").params.geometry
    exc.arm(np.array([[0.0, 0.0, -0.976, 0.0, 0.0, 0.0]]), geom)
    node = proto.cylinders[3]
    codec = proto.node_message(node, "RPDO")
    for k, expect_d in ((5, False), (20, True)):
        msg = can.Message(arbitration_id=codec.frame_id, data=codec.encode((1, 100.0), 9),
                          timestamp=(k * period + 1_500_000) / 1e9, is_extended_id=False)
        out = exc.on_tx("leg0", msg)
        assert codec.crc_ok(out.data) and codec.counter(out.data) == 9
        (_mode, f), _bad = codec.decode_payload(out.data)
        d = exc.e[0, k, 3] - 100.0
        assert exc.u[0, k, 3] == 100.0
        assert f == pytest.approx(exc.e[0, k, 3], abs=0.05)
        assert (abs(d) > 1e-9) == expect_d
    # the excitation acts in wrench Y only: J d_u has no other component
    dw = exc.J[0] @ (exc._d[0, 20])
    assert abs(dw[1]) > 1.0 and np.abs(np.delete(dw, 1)).max() < 1e-9 * abs(dw[1])


@pytest.mark.slow
def test_cli_margin_short_run(capsys):
    from tools.cli import main

    rc = main(["margin", "--ident", "periods=2", "--ident", "period_ticks=64",
               "--ident", "start_s=0.5", "--ident", "legs=[2]", "--ident", 'directions=["y"]',
               "--set", "scenario.duration_s=1.0", "--json"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out[-1])
    assert [(lp["leg"], lp["direction"]) for lp in res["loops"]] == [("RF", "y")]
    lp = res["loops"][0]
    assert len(lp["freq_hz"]) == len(lp["mag_db"]) > 3
    assert all(math.isfinite(x) for x in lp["mag_db"])
    assert res["final_mode"] == "ACTIVE"
