"""The plant ground-truth topic: name and JSON Schema (fields of plant.ground_truth.GroundTruth)."""

from __future__ import annotations

from firmware.telemetry import array_of, integer, number, obj

TRUTH_TOPIC = "/plant/truth"


def truth_schema(n_legs: int) -> dict:
    """JSON Schema of `GroundTruth.to_dict()` for a plant with `n_legs` legs (SI units)."""

    def per_leg(desc: str, k: int | None = None) -> dict:
        item = number() if k is None else array_of(number(), k)
        return array_of(item, n_legs, desc)

    return obj(
        "plant ground truth at the end of a control cycle",
        t_ns=integer("plant time [ns]"),
        body_pose=array_of(number(), 6, "body CoM x, y, z [m], roll, pitch, yaw [rad] in W"),
        body_twist=array_of(number(), 6, "body v [m/s], omega [rad/s] in W"),
        body_accel_z=number("vertical acceleration of the body CoM [m/s^2]"),
        plate_poses=per_leg("pose of B in A per leg [m, rad]", 6),
        plate_twists=per_leg("plate v [m/s], omega [rad/s] in W per leg", 6),
        strut_lengths=per_leg("true strut lengths [m]", 6),
        strut_forces=per_leg("transmitted axial strut forces [N], + pushes", 6),
        drive_modes=per_leg("drive mode per strut: 0 brake, 1 force", 6),
        contact_normal_n=per_leg("wheel contact normal force [N]"),
        contact_tangential_n=per_leg("wheel contact tangential force [N], + pushes forward"),
        support_n=per_leg("vertical ground force on each wheel [N]"),
        wheel_x_m=per_leg("world x of each wheel contact [m]"),
        distance_m=number("body x travelled [m]"),
    )
