"""What the plant knows for sure, for the recorder: a frozen snapshot per call (or per substep)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class GroundTruth:
    """True state at t_ns. Units SI; poses are (x, y, z, roll, pitch, yaw) with ZYX angles (paper
    Eq. 1).

    body_pose (6,) body CoM in W; body_twist (6,) (v, omega) in W; body_accel_z world vertical
    acceleration of the body CoM (m/s^2); plate_poses (n_legs, 6) pose of B in A; plate_twists
    (n_legs, 6) (v, omega) of the plate in W; strut_lengths, strut_forces (axial force actually
    transmitted, > 0 pushes), drive_modes (n_legs, 6); contact_normal_n, contact_tangential_n
    (longitudinal friction along the ground tangent, > 0 pushes the wheel forward), support_n
    (vertical ground force), wheel_x_m (world x of the contact point) (n_legs,); distance_m (body x
    travelled since start).
    """

    t_ns: int
    body_pose: np.ndarray
    body_twist: np.ndarray
    body_accel_z: float
    plate_poses: np.ndarray
    plate_twists: np.ndarray
    strut_lengths: np.ndarray
    strut_forces: np.ndarray
    drive_modes: np.ndarray
    contact_normal_n: np.ndarray
    contact_tangential_n: np.ndarray
    support_n: np.ndarray
    wheel_x_m: np.ndarray
    distance_m: float

    def to_dict(self) -> dict:
        """A JSON-able dict (numbers and nested lists)."""
        out: dict = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out
