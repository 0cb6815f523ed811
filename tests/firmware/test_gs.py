"""firmware/gs.py: the G/s integral module (Fig. 1, P = 0.12)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware.gs import GsModule, GsParams
from hal.config import Table
from hal.errors import ConfigError


def test_per_sample_integration_and_clamp():
    g = GsModule(GsParams(gain=0.12, max_correction=(0.01,) * 6))
    e = np.array([0.01, -0.02, 0.0, 0.001, 0.0, 0.0])
    c1 = g.step(e, 0.5e-3)
    np.testing.assert_allclose(c1, 0.12 * e)
    c2 = g.step(e, 3e-3)  # per sample: the period does not change the gain
    np.testing.assert_allclose(c2, np.clip(0.24 * e, -0.01, 0.01))
    for _ in range(100):
        c = g.step(e, 0.5e-3)
    np.testing.assert_allclose(c, [0.01, -0.01, 0.0, 0.01, 0.0, 0.0])  # anti-windup clamp
    g.reset()
    np.testing.assert_array_equal(g.step(np.zeros(6), 0.5e-3), 0.0)


def test_per_second_mode_freeze_mask_and_nan():
    g = GsModule(GsParams(gain=2.0, mode="per_second", axes=(True, False) * 3))
    c = g.step(np.ones(6) * 0.001, 0.01)
    np.testing.assert_allclose(c, [2e-5, 0, 2e-5, 0, 2e-5, 0])
    np.testing.assert_allclose(g.step(np.ones(6), 0.01, freeze=True), c)
    np.testing.assert_allclose(g.step(np.full(6, np.nan), 0.01), c)


def test_removes_offset_on_a_plant_with_steady_bias():
    """Inner loop modelled as y = r_mpc - bias (e.g. friction): G/s drives y to y_r."""
    g = GsModule(GsParams())
    y_r = np.array([0.0, 0.0, -0.976, 0.0, 0.05, 0.0])
    bias = np.array([0.001, 0.0, -0.002, 0.0, 0.003, 0.0])
    y = y_r - bias
    for _ in range(200):
        y = y_r + g.step(y_r - y, 0.5e-3) - bias
    np.testing.assert_allclose(y, y_r, atol=1e-9)


def test_from_table_refuses_bad_values():
    d = dict(gain=0.12, mode="per_sample", max_correction=[0.02] * 6, axes=[1] * 6)
    assert GsModule(GsParams.from_table(Table(d, "f.toml", "gs"))).p.gain == 0.12
    with pytest.raises(ConfigError, match=r"'gs.mode'"):
        GsParams.from_table(Table(dict(d, mode="per_hour"), "f.toml", "gs"))
    with pytest.raises(ConfigError, match=r"'gs.axes'"):
        GsParams.from_table(Table(dict(d, axes=[0.5] * 6), "f.toml", "gs"))
