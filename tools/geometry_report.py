"""What the leg geometry allows: strut-length and conditioning ranges over the test workspace, and
the force-limited minimum time of the paper's 0.15 m X step (the physical limit Table 2's rise
times are judged against, DESIGN.md "Scenarios"). A tool, not firmware: it runs offline.

Workspace of the paper's tests (defined here, docs/geometry.md): x, y within +-0.16 m, z within
neutral +-0.12 m, roll and pitch within +-0.15 rad, yaw within +-0.10 rad.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from firmware.dynamics import GRAVITY_A, gravity_wrench
from firmware.geometry import LegGeometry, PlateParams
from firmware.kinematics import inverse_kinematics, jacobian
from tools.errors import UsageError

WORKSPACE_HALF_RANGES = (0.16, 0.16, 0.12, 0.15, 0.15, 0.10)
"""Half-widths of the test workspace about the neutral pose: m, m, m, rad, rad, rad."""


def workspace_poses(
    geom: LegGeometry,
    half_ranges: Sequence[float] = WORKSPACE_HALF_RANGES,
    *,
    n_random: int = 2000,
    seed: int = 0,
) -> np.ndarray:
    """(n,6) poses: the 3^6 grid {-h, 0, +h} per coordinate (corners included) about neutral,
    then `n_random` uniform samples from a generator seeded with `seed`."""
    h = np.asarray(half_ranges, dtype=float)
    grid = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=6))) * h
    rng = np.random.default_rng(seed)
    rand = rng.uniform(-1.0, 1.0, size=(n_random, 6)) * h
    return np.vstack([grid, rand]) + geom.neutral_pose()


def workspace_ranges(
    geom: LegGeometry,
    half_ranges: Sequence[float] = WORKSPACE_HALF_RANGES,
    *,
    n_random: int = 2000,
    seed: int = 0,
) -> dict:
    """Strut length range (m) and 2-norm condition number range of J_p (Eq. 10) over the workspace.

    Returns dict(n_poses, length_min_m, length_max_m, stroke_m, cond_neutral, cond_min, cond_max,
    worst_pose) where worst_pose is the sampled pose of the largest condition number.
    """
    poses = workspace_poses(geom, half_ranges, n_random=n_random, seed=seed)
    lengths = np.empty((len(poses), 6))
    conds = np.empty(len(poses))
    for k, q in enumerate(poses):
        lengths[k] = inverse_kinematics(geom, q)[0]
        conds[k] = np.linalg.cond(jacobian(geom, q))
    worst = int(conds.argmax())
    return {
        "n_poses": len(poses),
        "half_ranges": list(half_ranges),
        "length_min_m": float(lengths.min()),
        "length_max_m": float(lengths.max()),
        "stroke_m": float(lengths.max() - lengths.min()),
        "cond_neutral": float(np.linalg.cond(jacobian(geom, geom.neutral_pose()))),
        "cond_min": float(conds.min()),
        "cond_max": float(conds.max()),
        "worst_pose": poses[worst].tolist(),
    }


def accel_limits(
    geom: LegGeometry,
    plate: PlateParams,
    x_m: float,
    force_limit_n: float,
    gravity: Sequence[float] = GRAVITY_A,
) -> tuple[float, float, np.ndarray]:
    """(a_min, a_max, f_static) of a pure X acceleration of the hanging plate at neutral + x.

    At rest or moving purely along X (omega = 0, so C_p nu = 0) the strut forces are affine in the
    acceleration a: f(a) = J^-1 (M [a,0,0,0,0,0] - w_g) = f_static + a f_unit (Eq. 10); every
    |f_i| <= force_limit_n bounds a by a ratio test. m/s^2, m/s^2, N.
    """
    q = geom.neutral_pose()
    q[0] += x_m
    J = jacobian(geom, q)
    f_static = np.linalg.solve(J, -gravity_wrench(plate, gravity))
    f_unit = np.linalg.solve(J, np.array([plate.mass_kg, 0.0, 0.0, 0.0, 0.0, 0.0]))
    if np.abs(f_static).max() > force_limit_n:
        raise UsageError(
            f"holding the plate at x = {x_m:.3f} m already needs {np.abs(f_static).max():.0f} N "
            f"> the {force_limit_n:.0f} N limit"
        )
    hi = np.where(f_unit > 0, force_limit_n - f_static, -force_limit_n - f_static)
    lo = np.where(f_unit > 0, -force_limit_n - f_static, force_limit_n - f_static)
    with np.errstate(divide="ignore"):
        a_max = float(np.min(np.where(f_unit != 0, hi / f_unit, np.inf)))
        a_min = float(np.max(np.where(f_unit != 0, lo / f_unit, -np.inf)))
    return a_min, a_max, f_static


def phase_plane_profile(
    x: np.ndarray, a_accel: np.ndarray, a_decel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Time-optimal rest-to-rest profile on the grid x (m) with position-dependent limits.

    a_accel (> 0) and a_decel (> 0, the deceleration magnitude) in m/s^2 at each grid point.
    Forward curve: accelerate from rest at x[0] with the bound of each segment (the smaller of its
    two ends); backward curve: decelerate to rest at x[-1]; the profile is their minimum, the
    switch is where they meet. Each segment has constant acceleration, so v^2 is linear in x and
    its time is exactly 2 dx / (v0 + v1). Returns (v (m/s), t (s)) at the grid points.
    """
    dx = np.diff(x)
    seg_acc = np.minimum(a_accel[:-1], a_accel[1:])
    seg_dec = np.minimum(a_decel[:-1], a_decel[1:])
    v2_fwd = np.concatenate([[0.0], np.cumsum(2.0 * seg_acc * dx)])
    v2_bwd = np.concatenate([np.cumsum((2.0 * seg_dec * dx)[::-1])[::-1], [0.0]])
    v = np.sqrt(np.minimum(v2_fwd, v2_bwd))
    t = np.concatenate([[0.0], np.cumsum(2.0 * dx / (v[:-1] + v[1:]))])
    return v, t


def min_step_time(
    geom: LegGeometry,
    plate: PlateParams,
    distance_m: float = 0.15,
    force_limit_n: float = 700.0,
    *,
    n_points: int = 2001,
    gravity: Sequence[float] = GRAVITY_A,
) -> dict:
    """Force-limited minimum time of a rest-to-rest X step of the hanging plate.

    Every strut force stays within +-force_limit_n (N); y, z and the attitude stay at neutral.
    Returns dict(min_time_s, rise_time_10_90_s, peak_accel_mps2, peak_decel_mps2,
    peak_velocity_mps, switch_x_m, static_force_n, distance_m, force_limit_n).
    """
    if not (distance_m > 0 and force_limit_n > 0):
        raise UsageError("distance_m and force_limit_n must be positive")
    x = np.linspace(0.0, distance_m, n_points)
    a_acc = np.empty(n_points)
    a_dec = np.empty(n_points)
    f_static = None
    for k, xk in enumerate(x):
        a_min, a_max, f0 = accel_limits(geom, plate, float(xk), force_limit_n, gravity)
        a_acc[k], a_dec[k] = a_max, -a_min
        if f_static is None:
            f_static = f0
    if a_acc.min() <= 0 or a_dec.min() <= 0:
        raise UsageError("the force limit leaves no acceleration margin along the step")
    v, t = phase_plane_profile(x, a_acc, a_dec)
    switch = int(np.argmax(v))
    t10, t90 = np.interp([0.1 * distance_m, 0.9 * distance_m], x, t)
    return {
        "min_time_s": float(t[-1]),
        "rise_time_10_90_s": float(t90 - t10),
        "peak_accel_mps2": float(a_acc[: switch + 1].max()),
        "peak_decel_mps2": float(a_dec[switch:].max()),
        "peak_velocity_mps": float(v[switch]),
        "switch_x_m": float(x[switch]),
        "static_force_n": [float(f) for f in f_static],
        "distance_m": float(distance_m),
        "force_limit_n": float(force_limit_n),
    }


def constant_accel_step_time(distance_m: float, accel: float, decel: float) -> float:
    """Rest-to-rest time with constant limits: sqrt(2 d (a + b) / (a b)), s (for checks)."""
    return math.sqrt(2.0 * distance_m * (accel + decel) / (accel * decel))
