"""Terrain: one height profile per side (left, right), piecewise linear in world x.

CSV format (users bring their own), header exactly `x_m,z_left_m,z_right_m`, then at least two rows;
x strictly increasing, heights in metres above flat ground, linear between points, flat z = 0 before
the
first and after the last point. World X is the direction of travel; the body centre starts at x = 0.

Built-in profiles: "flat" and "speed-bumps" (plant/terrain/speed-bumps.csv: the paper's Sec. 5.2
bumps,
8 cm x 80 cm then 11 cm x 68 cm, under the LEFT wheels; cosine humps, see docs/plant.md).

Each side becomes a pymunk.Space of static segments in the wheel's rolling plane (pymunk x = world
x,
pymunk y = world z), queried by plant/contact.py.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymunk

from plant.errors import TerrainError

HEADER = ["x_m", "z_left_m", "z_right_m"]
TERRAIN_DIR = Path(__file__).with_name("terrain")
BUILTIN = {"speed-bumps": TERRAIN_DIR / "speed-bumps.csv"}
FLAT_EXTENT_M = 10_000.0  # the flat run-in/run-out segments reach this far from the profile


@dataclass(frozen=True)
class Terrain:
    """Height profiles z_left(x), z_right(x) (m) sampled at x (m); side 0 = left, 1 = right."""

    name: str
    x_m: np.ndarray
    z_m: np.ndarray  # (2, n): row 0 left, row 1 right
    _spaces: list[pymunk.Space] = field(default_factory=list, repr=False, compare=False)

    def height(self, x_m: float | np.ndarray, side: int) -> np.ndarray:
        """Ground height (m) under world x on `side` (0 left, 1 right): linear, 0 outside the
        profile.
        """
        return np.interp(x_m, self.x_m, self.z_m[side], left=0.0, right=0.0)

    def max_height(self, side: int) -> float:
        return float(max(self.z_m[side].max(), 0.0))

    def polyline(self, side: int) -> list[tuple[float, float]]:
        """The side's profile as (x, z) vertices including the flat run-in and run-out, m."""
        pts = [(-FLAT_EXTENT_M, 0.0)] + [
            (float(a), float(b)) for a, b in zip(self.x_m, self.z_m[side], strict=True)
        ]
        pts.append((float(self.x_m[-1]) + FLAT_EXTENT_M, 0.0))
        # A profile that starts or ends off the ground steps vertically to z = 0 there: the format
        # says "flat z = 0 outside", and the vertical segment is exactly that step.
        if pts[1][1] != 0.0:
            pts.insert(1, (pts[1][0], 0.0))
        if pts[-2][1] != 0.0:
            pts.insert(-1, (pts[-2][0], 0.0))
        return pts

    def space(self, side: int) -> pymunk.Space:
        """The pymunk Space holding this side's static segments (built on first use)."""
        if not self._spaces:
            self._spaces.extend(_build_space(self.polyline(s)) for s in (0, 1))
        return self._spaces[side]


def _build_space(pts: list[tuple[float, float]]) -> pymunk.Space:
    space = pymunk.Space()
    segs = [pymunk.Segment(space.static_body, p0, p1, 0.0) for p0, p1 in itertools.pairwise(pts)]
    space.add(*segs)
    return space


def flat() -> Terrain:
    """Flat ground z = 0 on both sides."""
    return Terrain("flat", np.array([0.0, 1.0]), np.zeros((2, 2)))


def load_terrain(spec: str) -> Terrain:
    """`spec` = "flat", "speed-bumps" or a CSV path; raises TerrainError with one line."""
    if spec == "flat":
        return flat()
    path = BUILTIN.get(spec, Path(spec))
    return read_csv(path, name=spec if spec in BUILTIN else path.name)


def read_csv(path: Path, name: str | None = None) -> Terrain:
    """Parse a terrain CSV (format in the module docstring)."""
    label = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TerrainError(
            f"{path}: terrain file not found (or use 'flat', 'speed-bumps')"
        ) from None
    except IsADirectoryError:
        raise TerrainError(f"{path}: is a directory, expected a terrain CSV file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TerrainError(f"{path}: cannot read: {e}") from None
    rows = [r for r in csv.reader(text.splitlines())]
    if not rows or [c.strip() for c in rows[0]] != HEADER:
        got = ",".join(rows[0]) if rows else "<empty file>"
        raise TerrainError(
            f"{label}: row 1: header must be exactly '{','.join(HEADER)}' (got '{got}')"
        )
    xs: list[float] = []
    zl: list[float] = []
    zr: list[float] = []
    for i, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 3:
            raise TerrainError(f"{label}: row {i}: expected 3 values, got {len(row)}")
        vals = []
        for col, cell in zip(HEADER, row, strict=True):
            try:
                v = float(cell)
            except ValueError:
                raise TerrainError(
                    f"{label}: row {i}: {col} is not a number ('{cell.strip()}')"
                ) from None
            if not math.isfinite(v):
                raise TerrainError(f"{label}: row {i}: {col} must be finite (got {cell.strip()})")
            vals.append(v)
        if xs and vals[0] <= xs[-1]:
            raise TerrainError(f"{label}: row {i}: x must increase ({vals[0]} after {xs[-1]})")
        xs.append(vals[0])
        zl.append(vals[1])
        zr.append(vals[2])
    if len(xs) < 2:
        raise TerrainError(f"{label}: too few rows: need at least 2 data rows, got {len(xs)}")
    return Terrain(name or label, np.array(xs), np.array([zl, zr]))
