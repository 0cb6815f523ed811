"""Leg geometry (an inverted Stewart platform) and moving-plate inertia: `[geometry]`, `[plate]`.

Base joints a_i lie on a circle in the plane z = 0 of frame A, plate joints b_i on a circle in the
plane z = 0 of frame B; the plate hangs below the base, so the neutral pose is
(0, 0, -neutral_height_m, 0, 0, 0) (docs/conventions.md). Strut i joins a_i to b_i
(paper Fig. 3, vector loop l_i = p + R b_i - a_i). Values from paper Table 1; lengths in m,
mass in kg, inertia in kg m^2 about the plate's centre of mass, which is B's origin.

Validation refuses layouts that cannot be a Stewart platform: non-positive radii or height,
angles that are not 6 distinct values on the circle (two joints would coincide), a zero-length
strut, or a Jacobian that is singular at the neutral pose.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hal.config import Table

NEUTRAL_COND_MAX = 1e6
"""A layout whose strut Jacobian at neutral is worse conditioned than this is refused (-)."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """Joint positions of one leg. Arrays are read-only.

    base_joints: (6,3) a_i in frame A, m.  plate_joints: (6,3) b_i in frame B, m.
    neutral_height_m: distance between the joint planes at the neutral pose, m.
    """

    base_joints: np.ndarray
    plate_joints: np.ndarray
    neutral_height_m: float
    # (3,6) contiguous copies: the kinematics hot path works on rows x, y, z of all six struts
    base_cols: np.ndarray = field(init=False, repr=False)
    plate_cols: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("base_joints", "plate_joints"):
            a = _frozen(getattr(self, name))
            if a.shape != (6, 3):
                raise ValueError(f"LegGeometry.{name} must be (6, 3), got {a.shape}")
            object.__setattr__(self, name, a)
            object.__setattr__(self, name.replace("joints", "cols"), _frozen(a.T.copy()))
        object.__setattr__(self, "neutral_height_m", float(self.neutral_height_m))

    def neutral_pose(self) -> np.ndarray:
        """(0, 0, -neutral_height_m, 0, 0, 0): plate level, centred below the base, m and rad."""
        return np.array([0.0, 0.0, -self.neutral_height_m, 0.0, 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class PlateParams:
    """Moving plate rigid-body parameters (paper Table 1, Eq. 4).

    mass_kg: m_p, kg.  inertia: (3,3) I_p about the centre of mass in frame B, kg m^2 (read-only).
    """

    mass_kg: float
    inertia: np.ndarray
    # I_p^-1, kept because the LTV model needs it every control cycle
    inertia_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        a = _frozen(self.inertia)
        if a.shape != (3, 3):
            raise ValueError(f"PlateParams.inertia must be (3, 3), got {a.shape}")
        object.__setattr__(self, "inertia", a)
        object.__setattr__(self, "mass_kg", float(self.mass_kg))
        object.__setattr__(self, "inertia_inv", _frozen(np.linalg.inv(a)))


def circle_joints(radius_m: float, angles_rad: Sequence[float]) -> np.ndarray:
    """(n,3) points radius*(cos a, sin a, 0), m."""
    a = np.asarray(angles_rad, dtype=float)
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros_like(a)])


def leg_geometry(
    base_diameter_m: float,
    plate_diameter_m: float,
    neutral_height_m: float,
    base_angles_deg: Sequence[float],
    plate_angles_deg: Sequence[float],
) -> LegGeometry:
    """Build a `LegGeometry` from the circle layout (no validation; see `geometry_from_table`)."""
    return LegGeometry(
        base_joints=circle_joints(base_diameter_m / 2.0, np.radians(base_angles_deg)),
        plate_joints=circle_joints(plate_diameter_m / 2.0, np.radians(plate_angles_deg)),
        neutral_height_m=float(neutral_height_m),
    )


def neutral_jacobian_cond(geom: LegGeometry) -> float:
    """2-norm condition number of J_p (paper Eq. 10) at the neutral pose (-)."""
    # local import: kinematics imports this module
    from firmware.kinematics import jacobian

    return float(np.linalg.cond(jacobian(geom, geom.neutral_pose())))


def _check_angles(t: Table, name: str, angles_deg: Sequence[float]) -> None:
    wrapped = sorted(a % 360.0 for a in angles_deg)
    gaps = [b - a for a, b in itertools.pairwise(wrapped)]
    gaps.append(wrapped[0] + 360.0 - wrapped[-1])
    if min(gaps) < 1e-6:
        raise t.error(name, "must be 6 distinct angles on the circle (two joints coincide)")


def geometry_from_table(t: Table) -> LegGeometry:
    """Parse and validate `[geometry]` (keys of docs/conventions.md); mm/deg converted to m/rad."""
    base_d = t.float("base_joint_circle_diameter_mm", "mm", positive=True)
    plate_d = t.float("plate_joint_circle_diameter_mm", "mm", positive=True)
    height = t.float("neutral_height_mm", "mm", positive=True)
    base_a = t.floats("base_joint_angles_deg", "deg", length=6)
    plate_a = t.floats("plate_joint_angles_deg", "deg", length=6)
    t.done()
    _check_angles(t, "base_joint_angles_deg", base_a)
    _check_angles(t, "plate_joint_angles_deg", plate_a)
    geom = leg_geometry(base_d / 1e3, plate_d / 1e3, height / 1e3, base_a, plate_a)
    struts = geom.plate_joints + geom.neutral_pose()[:3] - geom.base_joints
    lengths = np.sqrt(np.einsum("ij,ij->i", struts, struts))
    if lengths.min() < 1e-6:
        raise t.error("neutral_height_mm", f"gives a zero-length strut {int(lengths.argmin())}")
    cond = neutral_jacobian_cond(geom)
    if not math.isfinite(cond) or cond > NEUTRAL_COND_MAX:
        raise t.error(
            "plate_joint_angles_deg",
            f"with base_joint_angles_deg gives a singular leg at the neutral pose "
            f"(Jacobian condition number {cond:.3g} > {NEUTRAL_COND_MAX:.0g})",
        )
    return geom


def plate_from_table(t: Table) -> PlateParams:
    """Parse and validate `[plate]`: positive mass, diagonal inertia that a rigid body can have."""
    mass = t.float("mass_kg", "kg", positive=True)
    diag = t.floats("inertia_kgm2", "kg m^2", length=3)
    t.done()
    if min(diag) <= 0.0:
        raise t.error("inertia_kgm2", f"must be positive definite (got {list(diag)})")
    ixx, iyy, izz = diag
    # principal moments of a real body obey the triangle inequality (equality: a flat lamina,
    # which is what Table 1's 0.32 + 0.32 = 0.64 describes); allow rounding at equality
    slack = 1e-9 * sum(diag)
    if ixx + iyy < izz - slack or iyy + izz < ixx - slack or izz + ixx < iyy - slack:
        raise t.error(
            "inertia_kgm2",
            f"is not the inertia of a rigid body: each moment must be <= the sum of the other "
            f"two (got {list(diag)})",
        )
    return PlateParams(mass_kg=mass, inertia=np.diag(diag))
