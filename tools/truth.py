"""The plant ground-truth topic: its name, JSON Schema and message (from plant.ground_truth).

Per-leg 6-vectors go into one object per leg (``legs[i].plate_pose``): the viewers parse arrays
of numbers and arrays of objects but not arrays of arrays. Per-leg scalars stay arrays of numbers
(``support_n[i]``). Foxglove plot paths: ``/plant/truth.legs[0].plate_pose[2]``,
``/plant/truth.support_n[1]``.
"""

from __future__ import annotations

from typing import Any

from firmware.telemetry import array_of, integer, number, obj

TRUTH_TOPIC = "/plant/truth"

_LEG_VECTORS = {  # message field: (GroundTruth attribute, description)
    "plate_pose": ("plate_poses", "pose of B in A: x, y, z [m], roll, pitch, yaw [rad]"),
    "plate_twist": ("plate_twists", "plate v [m/s], omega [rad/s] in W"),
    "strut_lengths": ("strut_lengths", "true strut lengths [m]"),
    "strut_forces": ("strut_forces", "transmitted axial strut forces [N], + pushes"),
    "drive_modes": ("drive_modes", "drive mode per strut: 0 brake, 1 force"),
}
_LEG_SCALARS = {
    "contact_normal_n": "wheel contact normal force [N]",
    "contact_tangential_n": "wheel contact tangential force [N], + pushes forward",
    "support_n": "vertical ground force on each wheel [N]",
    "wheel_x_m": "world x of each wheel contact [m]",
}


def truth_schema(n_legs: int) -> dict:
    """JSON Schema of `truth_message` for a plant with `n_legs` legs (SI units)."""
    leg = obj(
        "one leg's true state",
        **{k: array_of(number(), 6, d) for k, (_, d) in _LEG_VECTORS.items()},
    )
    return obj(
        "plant ground truth at the end of a control cycle",
        t_ns=integer("plant time [ns]"),
        body_pose=array_of(number(), 6, "body CoM x, y, z [m], roll, pitch, yaw [rad] in W"),
        body_twist=array_of(number(), 6, "body v [m/s], omega [rad/s] in W"),
        body_accel_z=number("vertical acceleration of the body CoM [m/s^2]"),
        legs=array_of(leg, n_legs, "per leg i = 0..n-1"),
        **{k: array_of(number(), n_legs, d) for k, d in _LEG_SCALARS.items()},
        distance_m=number("body x travelled [m]"),
    )


def truth_message(gt: Any) -> dict[str, Any]:
    """The `/plant/truth` message of a `plant.ground_truth.GroundTruth` snapshot."""
    per_leg = {k: getattr(gt, attr).tolist() for k, (attr, _) in _LEG_VECTORS.items()}
    n = len(per_leg["plate_pose"])
    return {
        "t_ns": gt.t_ns,
        "body_pose": gt.body_pose.tolist(),
        "body_twist": gt.body_twist.tolist(),
        "body_accel_z": float(gt.body_accel_z),
        "legs": [{k: v[i] for k, v in per_leg.items()} for i in range(n)],
        **{k: getattr(gt, k).tolist() for k in _LEG_SCALARS},
        "distance_m": float(gt.distance_m),
    }
