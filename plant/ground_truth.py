"""What the plant knows for sure, for the recorder: a frozen snapshot per call (or per substep).

The snapshot's poses (rotations to ZYX angles, plate positions in their legs' frames) come from
one compiled call (`poses_into`, held to its numpy form `poses_reference` by
tests/plant/test_robot.py): they are the costly part of a snapshot taken every control cycle."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from hal.jit import kernel
from plant.geometry import euler_zyx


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


@kernel
def poses_into(pos, rot, offsets, body_pose, plate_poses):
    """The poses of a snapshot, compiled: `body_pose` (6,) = body CoM in W and its ZYX angles,
    `plate_poses` (n, 6) = each plate's B in its leg's A (origin at the body-frame `offsets[i]`,
    axes the body's) and the ZYX angles of R_b^T R_p (paper Eq. 1). pos (n+1, 3) and rot
    (n+1, 3, 3) as `Mechanism.P`/`R` (row n the body). `poses_reference` is the numpy form."""
    n = pos.shape[0] - 1
    rb = rot[n]
    rel = np.empty((3, 3))
    for c in range(3):
        body_pose[c] = pos[n, c]
    _angles_into(rb, body_pose, 3)
    for i in range(n):
        for c in range(3):  # rows: R_b^T (p_p - (p_b + R_b offset))
            s = 0.0
            for j in range(3):
                o = pos[n, j] + (rb[j, 0] * offsets[i, 0] + rb[j, 1] * offsets[i, 1]
                                 + rb[j, 2] * offsets[i, 2])
                s += (pos[i, j] - o) * rb[j, c]
            plate_poses[i, c] = s
        for a in range(3):
            for b in range(3):
                rel[a, b] = rb[0, a] * rot[i, 0, b] + rb[1, a] * rot[i, 1, b] \
                    + rb[2, a] * rot[i, 2, b]
        _angles_into(rel, plate_poses[i], 3)


@kernel
def _angles_into(r, out, at):
    """ZYX angles (roll, pitch, yaw) of rotation r into out[at:at+3] (`geometry.euler_zyx`)."""
    out[at] = math.atan2(r[2, 1], r[2, 2])
    out[at + 1] = -math.asin(min(max(r[2, 0], -1.0), 1.0))
    out[at + 2] = math.atan2(r[1, 0], r[0, 0])


def poses_reference(pos: np.ndarray, rot: np.ndarray, offsets: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """`poses_into` in numpy: (body_pose (6,), plate_poses (n, 6))."""
    n = pos.shape[0] - 1
    rb = rot[n]
    rel = np.concatenate([rb[None], np.einsum("ij,njk->nik", rb.T, rot[:n])])
    angles = euler_zyx(rel)
    p_ab = (pos[:n] - (pos[n] + offsets @ rb.T)) @ rb
    return np.concatenate([pos[n], angles[0]]), np.concatenate([p_ab, angles[1:]], axis=1)
