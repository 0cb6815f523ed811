"""tools/scenarios/speed_bumps.py: the force metric in true newtons (a biased cell is no error)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tools.cli import main

PERIOD = 0.003
DATA = Path(__file__).resolve().parents[1] / "data"


def _series(cell_bias_n: float):
    """4 s rolling from 1 s: LF tracks a target that is its (biased) reading at enable, 600 N
    true + `cell_bias_n`, with a 30 N sine error in the true support; the other legs hold pose.
    The enable tick's truth jumps (the switch to force control): not part of the offset."""
    from tools.logtools.series import LogSeries

    t = np.arange(0, round(4.0 / PERIOD)) * PERIOD
    items = []
    for tk in t:
        tn = round(tk * 1e9)
        err = 30.0 * np.sin(2 * np.pi * 2.0 * tk) if tk >= 1.0 else 0.0
        support = [600.0 + err, 600.0, 600.0, 600.0]
        jump = [500.0 if 0.2995 <= tk < 0.31 else 0.0, 0.0, 0.0, 0.0]
        items.append(("/plant/truth", tn, {
            "body_pose": [0.0] * 6, "body_twist": [0.0] * 6, "body_accel_z": 0.0,
            "legs": [{"plate_pose": [0.0, 0.0, -0.9, 0.0, 0.0, 0.0]}] * 4,
            "contact_normal_n": [600.0] * 4, "support_n": list(np.add(support, jump)),
            "wheel_x_m": [0.5, -0.5, 0.5, -0.5], "distance_m": 0.0}))
        for i in range(4):
            items.append((f"/fw/leg{i}/control", tn,
                          {"command": [100.0] * 6, "f_target": 600.0 + cell_bias_n,
                           "f_meas": support[i] + cell_bias_n}))
    ctx = {"bumps": {"left": [], "right": []}, "dips": {"left": [], "right": []},
           "uneven": {"left": [], "right": []}, "tracking_legs": [0], "braked_legs": [],
           "enable_at_s": 0.3, "drive_start_s": 1.0, "force_limit_n": 700.0,
           "liftoff_below_n": 20.0, "saturation_within_n": 1.0, "oscillation_window_s": 1.0}
    return LogSeries.from_messages(items), {"scenario_context": json.dumps(ctx)}


@pytest.mark.parametrize("bias", [0.0, 20.0, -20.0])
def test_a_biased_cell_holding_the_true_support_is_no_error(bias):
    from tools.scenarios.speed_bumps import SPEED_BUMPS

    m = SPEED_BUMPS.metrics(*_series(bias))
    assert m["LF_force_target_n"] == pytest.approx(600.0)
    assert m["LF_force_rms_n"] == pytest.approx(30.0 / np.sqrt(2), rel=2e-3)
    assert m["LF_force_rms_pct"] == pytest.approx(100 * 30.0 / np.sqrt(2) / 600.0, rel=2e-3)


def _run(tmp_path: Path, capsys, name: str, *opts: str) -> dict:
    out = tmp_path / f"{name}.mcap"
    argv = ["run", "speed-bumps", "--duration", "4.0", "--out", str(out), "--no-plot", "--json",
            "--terrain", str(DATA / "bump1_near.csv"), "--legs", "all", *opts]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
def test_load_cell_bias_x4_costs_no_force_error_in_true_newtons(tmp_path, capsys):
    # the nominal bias bound 5 N and 4 x it, same seed: the same draws scaled
    nominal = _run(tmp_path, capsys, "nominal")
    biased = _run(tmp_path, capsys, "biased", "--set", "plant.sensors.load_cell_bias_n=20.0")
    for leg in ("LF", "LH", "RF", "RH"):
        a, b = nominal[f"{leg}_force_rms_n"], biased[f"{leg}_force_rms_n"]
        # within noise: the 2 N cell noise and what the controllers do with the shifted split
        assert b == pytest.approx(a, abs=0.15 * a + 2.0), leg
