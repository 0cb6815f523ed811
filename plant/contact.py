"""Wheel-terrain contact: pymunk gives the geometry, a compliant law gives the forces.

Each wheel is a pymunk.Circle (radius = wheel radius) on a kinematic body moved to the wheel centre's
(x, z) every substep; `Space.shape_query` against its side's static terrain segments returns contact
normals and penetration depths. Where the circle touches two segments (at a vertex of the profile)
the deepest contact is used, so a finely sampled profile does not double its stiffness.

Force law (all per wheel, SI):
- normal  `F_n = max(0, k_t d + c_t d_dot)` (Kelvin-Voigt tyre, clipped so the ground never pulls);
- friction: regularised Coulomb on the slip velocity `u` (longitudinal and lateral at the contact point)
  `F = -mu F_n u / sqrt(|u|^2 + v_eps^2)`, i.e. a damper of secant coefficient `mu F_n / sqrt(...)` that
  the integrator treats implicitly (plant/mechanism.py);
- rolling resistance: a force `C_rr F_n` opposing the rolling speed `r omega`, regularised the same way;
- drive: speed loop `tau = clip(K (omega_ref - omega), +/- tau_max)` at the wheel (through the 1:40 reducer).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pymunk

from plant.params import ContactParams, WheelParams
from plant.terrain import Terrain

QUERY_MARGIN_M = 1e-3  # a wheel whose lowest point is this far above the profile's top skips the query


class WheelContacts:
    """pymunk circles for the wheels; `query` returns the contact geometry of each."""

    def __init__(self, terrain: Terrain, sides: Sequence[int], radius_m: float) -> None:
        self.radius_m = radius_m
        self._spaces = [terrain.space(s) for s in sides]
        self._ceiling = [terrain.max_height(s) + QUERY_MARGIN_M for s in sides]
        self._bodies = [pymunk.Body(body_type=pymunk.Body.KINEMATIC) for _ in sides]
        self._shapes = [pymunk.Circle(b, radius_m) for b in self._bodies]
        n = len(sides)
        self._depth = np.zeros(n)
        self._normal = np.zeros((n, 2))

    def query(self, cx: np.ndarray, cz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Penetration depth (n,) m (>= 0) and ground normal (n, 2) (x, z), pointing out of the ground.

        `cx`, `cz`: wheel centre world x and z (m). A wheel not in contact reports depth 0, normal (0, 1).
        """
        depth, normal = self._depth, self._normal
        depth[:] = 0.0
        normal[:] = (0.0, 1.0)
        r = self.radius_m
        for i, space in enumerate(self._spaces):
            x, z = float(cx[i]), float(cz[i])
            if z - r > self._ceiling[i]:
                continue
            self._bodies[i].position = (x, z)
            best = 0.0
            for info in space.shape_query(self._shapes[i]):
                cps = info.contact_point_set
                d = -min(p.distance for p in cps.points)
                if d > best:
                    best = d
                    # pymunk's normal points from the query shape (wheel) into the ground.
                    normal[i] = (-cps.normal.x, -cps.normal.y)
            depth[i] = best
        return depth.copy(), normal.copy()


def normal_force(depth: np.ndarray, depth_rate: np.ndarray, p: ContactParams) -> np.ndarray:
    """Kelvin-Voigt tyre force (N) from penetration (m) and its rate (m/s), zero out of contact, never pulling."""
    f = p.tire_stiffness * depth + p.tire_damping * depth_rate
    return np.where(depth > 0.0, np.maximum(f, 0.0), 0.0)


def friction_coefficient(fn: np.ndarray, slip_t: np.ndarray, slip_y: np.ndarray, p: ContactParams) -> np.ndarray:
    """Secant damping (N s/m) of the regularised Coulomb friction: F = -c u, |F| -> mu F_n for |u| >> v_eps."""
    return p.friction_coeff * fn / np.sqrt(slip_t * slip_t + slip_y * slip_y + p.slip_reg_velocity_mps**2)


def rolling_coefficient(fn: np.ndarray, roll_speed: np.ndarray, p: ContactParams) -> np.ndarray:
    """Secant damping (N s/m) of rolling resistance: F = -c (r omega), |F| -> C_rr F_n when rolling."""
    return p.rolling_resistance_coeff * fn / np.sqrt(roll_speed * roll_speed + p.slip_reg_velocity_mps**2)


def drive_torque(omega_ref: float, omega: np.ndarray, w: WheelParams) -> np.ndarray:
    """Speed-loop torque at the wheel shaft (N m), limited by the motor torque times the reduction ratio."""
    lim = w.wheel_torque_limit_nm
    return np.clip(w.speed_gain_nm_s_per_rad * (omega_ref - omega), -lim, lim)
