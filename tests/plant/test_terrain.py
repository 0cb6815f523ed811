"""plant/terrain.py: built-in profiles, user CSV files, and the one-line refusal of bad ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant.errors import PlantError, TerrainError
from plant.terrain import load_terrain


def test_flat_is_zero_everywhere():
    t = load_terrain("flat")
    np.testing.assert_array_equal(t.height(np.array([-5.0, 0.0, 3.0, 100.0]), 0), 0.0)
    np.testing.assert_array_equal(t.height(np.array([-5.0, 0.0, 3.0, 100.0]), 1), 0.0)


def _extent(x: np.ndarray, z: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    sel = (x >= lo) & (x <= hi)
    raised = x[sel][z[sel] > 1e-9]
    return float(z[sel].max()), float(raised.max() - raised.min())


def test_speed_bumps_are_the_papers_two_under_the_left_wheels_only():
    t = load_terrain("speed-bumps")
    x = np.linspace(0.0, 12.0, 120_001)
    zl, zr = t.height(x, 0), t.height(x, 1)
    np.testing.assert_array_equal(zr, 0.0)
    h1, w1 = _extent(x, zl, 0.0, 5.0)
    h2, w2 = _extent(x, zl, 5.0, 12.0)
    assert h1 == pytest.approx(0.08, abs=1e-6) and w1 == pytest.approx(0.80, abs=0.011)
    assert h2 == pytest.approx(0.11, abs=1e-6) and w2 == pytest.approx(0.68, abs=0.011)
    # bump 1 ~2 m ahead of the front wheel (x = 0.486 m), bump 2 ~5.5 m (11 s at 0.5 m/s) later
    first = x[np.argmax(zl > 1e-9)]
    second = x[np.argmax((zl > 1e-9) & (x > 5.0))]
    assert first == pytest.approx(2.5, abs=0.011)
    assert second == pytest.approx(8.0, abs=0.011)


def test_user_csv_is_linear_between_points_and_flat_outside(tmp_path):
    f = tmp_path / "ramp.csv"
    f.write_text("x_m,z_left_m,z_right_m\n1.0,0.0,0.0\n2.0,0.1,0.0\n3.0,0.1,0.05\n")
    t = load_terrain(str(f))
    assert t.height(1.5, 0) == pytest.approx(0.05)
    assert t.height(2.5, 1) == pytest.approx(0.025)
    assert t.height(0.0, 0) == 0.0 and t.height(3.5, 0) == 0.0
    assert t.name == "ramp.csv"


def _write(tmp_path: Path, text: str) -> str:
    f = tmp_path / "terrain.csv"
    f.write_text(text)
    return str(f)


GOOD_HEAD = "x_m,z_left_m,z_right_m\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "x,zl,zr\n0,0,0\n1,0,0\n",
            "terrain.csv: row 1: header must be exactly 'x_m,z_left_m,z_right_m'",
        ),
        ("", "terrain.csv: row 1: header must be exactly"),
        (GOOD_HEAD + "0,0,0\n1,abc,0\n", "terrain.csv: row 3: z_left_m is not a number ('abc')"),
        (GOOD_HEAD + "0,0,0\n1,nan,0\n", "terrain.csv: row 3: z_left_m must be finite (got nan)"),
        (GOOD_HEAD + "0,0,0\n1,0\n", "terrain.csv: row 3: expected 3 values, got 2"),
        (
            GOOD_HEAD + "0,0,0\n1,0,0\n1.5,0,0\n2,0,0\n2.5,0,0\n2.0,0,0\n",
            "terrain.csv: row 7: x must increase (2.0 after 2.5)",
        ),
        (GOOD_HEAD + "0,0,0\n", "terrain.csv: too few rows: need at least 2 data rows, got 1"),
    ],
)
def test_malformed_files_get_one_line_naming_row_and_problem(tmp_path, text, message):
    with pytest.raises(TerrainError) as info:
        load_terrain(_write(tmp_path, text))
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, PlantError) and isinstance(info.value, ValueError)


def test_missing_file(tmp_path):
    with pytest.raises(TerrainError, match="terrain file not found"):
        load_terrain(str(tmp_path / "nope.csv"))
