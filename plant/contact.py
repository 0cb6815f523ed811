"""Wheel-terrain contact: pymunk gives the geometry, a compliant law gives the forces.

Each wheel is a pymunk.Circle (radius = wheel radius) on a kinematic body moved to the wheel
centre's
(x, z) every substep; `Space.shape_query` against its side's static terrain segments returns contact
normals and penetration depths. Where the circle touches two segments (at a vertex of the profile)
the deepest contact is used, so a finely sampled profile does not double its stiffness.

Force law (all per wheel, SI):
- normal  `F_n = max(0, k_t d + c_t d_dot)` (Kelvin-Voigt tyre, clipped so the ground never pulls);
- friction: the carcass in series with the friction limit mu F_n (plant/tyre.py);
- rolling resistance: a force `C_rr F_n` opposing the rolling speed `r omega`, sign(r omega)
  regularised over `rolling_reg_velocity_mps` (a damper the integrator treats implicitly);
- drive: PI speed loop at the wheel (through the 1:40 reducer),
  `tau = clip(K_p e + I, +/- tau_max)`, `e = omega_ref - omega`, with its integrator `I` (N m, plant
  state) advanced by `K_i e dt` after the torque is applied, frozen while the torque is clipped
  (conditional integration: anti-windup) and kept within +/- tau_max.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence

import numpy as np
import pymunk

from plant import kernels
from plant.params import ContactParams, WheelParams
from plant.terrain import Terrain

QUERY_MARGIN_M = (
    1e-3  # a wheel whose lowest point is this far above the profile's top skips the query
)


class WheelContacts:
    """pymunk circles for the wheels; `query` returns the contact geometry of each.

    Fast path (same result, no pymunk call): when the wheel's footprint [x - r, x + r] lies inside
    one segment's x-range, no other segment of the profile (a graph z(x)) can touch the circle, and
    pymunk's circle-segment contact reduces to the distance from the centre to that segment's line.
    That is the case on every long flat or straight stretch; anywhere else pymunk is queried.
    tests/plant/test_contact.py checks the two agree.
    """

    def __init__(self, terrain: Terrain, sides: Sequence[int], radius_m: float) -> None:
        self.radius_m = radius_m
        self._spaces = [terrain.space(s) for s in sides]
        self._ceiling = [terrain.max_height(s) + QUERY_MARGIN_M for s in sides]
        self._bodies = [pymunk.Body(body_type=pymunk.Body.KINEMATIC) for _ in sides]
        self._shapes = [pymunk.Circle(b, radius_m) for b in self._bodies]
        self._lines = [_segment_lines(terrain.polyline(s)) for s in sides]
        # the same profiles as segment arrays for the compiled substep (plant/kernels.py)
        self.segments, self.counts = kernels.segments([terrain.polyline(s) for s in sides])
        self.ceilings = list(self._ceiling)
        self.pymunk_queries = 0  # how often pymunk was asked (the fast path is not counted)

    def query(self, cx: np.ndarray, cz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Penetration depth (n,) m (>= 0) and ground normal (n, 2) (x, z), out of the ground.

        `cx`, `cz`: wheel centre world x and z (m). A wheel not in contact reports depth 0 and
        normal (0, 1).
        """
        depth, normal = self.query_lists(cx.tolist(), cz.tolist())
        return np.array(depth), np.array(normal)

    def query_lists(
        self, cx: Sequence[float], cz: Sequence[float]
    ) -> tuple[list[float], list[tuple[float, float]]]:
        """`query` on plain floats: depths and (nx, nz) normals as lists."""
        r = self.radius_m
        out_d: list[float] = []
        out_n: list[tuple[float, float]] = []
        for i, (x, z) in enumerate(zip(cx, cz, strict=True)):
            d, nrm = 0.0, (0.0, 1.0)
            if z - r <= self._ceiling[i]:
                xs, lines = self._lines[i]
                k = bisect.bisect_right(xs, x - r) - 1
                x0, z0, x1, nx, nz = lines[k]
                h = (x - x0) * nx + (z - z0) * nz
                if x + r <= x1 and h > 0.0:
                    if h < r:
                        d, nrm = r - h, (nx, nz)
                else:
                    d, nrm = self._pymunk_query(i, x, z)
            out_d.append(d)
            out_n.append(nrm)
        return out_d, out_n

    def query_pymunk(self, i: int, x: float, z: float) -> tuple[float, tuple[float, float]]:
        """Contact of wheel i at centre (x, z) from pymunk alone (deepest contact), for checks."""
        return self._pymunk_query(i, x, z)

    def _pymunk_query(self, i: int, x: float, z: float) -> tuple[float, tuple[float, float]]:
        self.pymunk_queries += 1
        self._bodies[i].position = (x, z)
        best, nrm = 0.0, (0.0, 1.0)
        for info in self._spaces[i].shape_query(self._shapes[i]):
            cps = info.contact_point_set
            d = -min(p.distance for p in cps.points)
            if d > best:
                # pymunk's normal points from the query shape (the wheel) into the ground.
                best, nrm = d, (-cps.normal.x, -cps.normal.y)
        return best, nrm


def _segment_lines(pts: list[tuple[float, float]]) -> tuple[list[float], list[tuple[float, ...]]]:
    """Segment start x's (for bisect) and per segment (x0, z0, x1, nx, nz) with the upward unit
    normal.
    """
    xs, lines = [], []
    for (x0, z0), (x1, z1) in itertools.pairwise(pts):
        length = math.hypot(x1 - x0, z1 - z0)
        xs.append(x0)
        lines.append((x0, z0, x1, -(z1 - z0) / length, (x1 - x0) / length))
    return xs, lines


def normal_force(depth: float, depth_rate: float, p: ContactParams) -> float:
    """Kelvin-Voigt tyre force (N) from penetration (m) and its rate (m/s); 0 out of contact and
    never pulling.
    """
    if depth <= 0.0:
        return 0.0
    return max(p.tire_stiffness * depth + p.tire_damping * depth_rate, 0.0)


def rolling_coefficient(fn: float, roll_speed: float, p: ContactParams) -> float:
    """Secant damping (N s/m) of rolling resistance: F = -c (r omega), |F| -> C_rr F_n rolling."""
    return (
        p.rolling_resistance_coeff
        * fn
        / math.sqrt(roll_speed * roll_speed + p.rolling_reg_velocity_mps**2)
    )


def drive_torque(
    omega_ref: float, omega: float, integral: float, dt: float, w: WheelParams
) -> tuple[float, float]:
    """PI speed loop of a wheel drive: (torque at the wheel shaft N m, next integrator N m).

    `omega_ref`, `omega`: speed reference and wheel speed relative to the plate (rad/s);
    `integral`: the integrator's state (N m); `dt`: the substep (s). The torque is limited to the
    motor's torque x the reduction ratio; the integrator does not wind up against that limit.
    """
    lim = w.wheel_torque_limit_nm
    e = omega_ref - omega
    u = w.speed_gain_nm_s_per_rad * e + integral
    tau = min(max(u, -lim), lim)
    # conditional integration: frozen while clipped (with |I| <= lim, clipped means e drives it on)
    if u == tau:
        integral = min(max(integral + w.speed_integral_gain_nm_per_rad * e * dt, -lim), lim)
    return tau, integral
