"""The topic contract (docs/topics.md) as JSON Schemas, for producers in tools/ and for tests.

The firmware declares its own schemas through `firmware.telemetry` (it cannot import tools/);
these are the reference shapes of the same topics, and the ones the plant-truth producer and the
synthetic test logs use. `/can/<bus>` is `tools.recorder.CAN_FRAME_SCHEMA`.
"""

from __future__ import annotations

from tools.logtools.schema import (
    DIALECT,
    array,
    boolean,
    integer,
    mapping,
    nested,
    number,
    object_schema,
    string,
    vector,
)

POSE = "m, m, m, rad, rad, rad"
TWIST = "m/s, m/s, m/s, rad/s, rad/s, rad/s"

FW_MODE = object_schema(
    {
        "mode": string("mode entered: BOOT, WAIT_SENSORS, STANDBY, ACTIVE, FAULT, SAFE"),
        "previous": string("mode left"),
        "reason": string("why"),
    },
    title="firmware mode transition",
)

FW_ESTIMATE = object_schema(
    {
        "pose": vector(6, POSE, "plate pose q of B in A (Eq. 1)"),
        "twist": vector(6, TWIST, "plate twist nu in A"),
        "strut_lengths": vector(6, "m", "measured strut lengths L_i"),
        "strut_forces": vector(6, "N", "measured strut forces f_i, > 0 pushes"),
        "support_force": number("N", "ground support force estimate, > 0 = ground pushes up"),
        "fk_iterations": integer("", "Newton-Raphson iterations of forward kinematics", minimum=0),
        "fk_status": string("forward kinematics outcome"),
        "valid": boolean("estimate usable by the controllers"),
    },
    title="leg estimate",
)

FW_CONTROL = object_schema(
    {
        "controller": string("inner loop in use (mpc, pi, ...)"),
        "ref": vector(6, POSE, "pose reference"),
        "command": vector(6, "N", "strut force commands"),
        "mpc_status": string("QP solver status"),
        "mpc_iterations": integer("", "QP iterations", minimum=0),
        "mpc_solve_time_s": number("s", "QP solve wall time (nondeterministic)"),
        "mpc_cost": number("", "QP objective"),
        "mpc_slack": number("", "output-constraint slack sigma (Eq. 13)"),
        "fallback": boolean("a fallback command was used"),
        "z_offset": number("m", "impedance Z offset added to the reference (Eqs. 14-27)"),
        "f_target": number("N", "support force target"),
        "f_meas": number("N", "support force measured"),
        "imp_e": number("m", "impedance position error e"),
        "imp_e_dot": number("m/s", "impedance velocity error"),
        "imp_w": number("", "adaptive impedance weight/state (Eq. 20-27)"),
    },
    title="leg control",
)

FW_IMU = object_schema(
    {
        "gyro": vector(3, "rad/s", "body angular rate"),
        "accel": vector(3, "m/s^2", "specific force"),
        "roll": number("rad", "body roll"),
        "pitch": number("rad", "body pitch"),
        "valid": boolean("IMU data fresh and consistent"),
    },
    title="IMU",
)

FW_EXECUTIVE = object_schema(
    {
        "tick": integer("", "executive tick counter", minimum=0),
        "exec_ns": mapping(integer("ns"), "task", "execution time per task (nondeterministic)"),
        "overruns": mapping(integer(""), "task", "overrun count per task (nondeterministic)"),
    },
    title="executive timing",
)
EXECUTIVE_NONDETERMINISTIC = ("exec_ns", "overruns")

_COUNTERS = {
    k: integer("", f"{k} count", minimum=0)
    for k in ("timeout", "repeat", "skip", "crc", "length", "range", "unknown")
}
FW_HAL = {
    "$schema": DIALECT,
    "title": "HAL counters: {bus: {node: counters}}",
    "type": "object",
    "additionalProperties": mapping(nested(_COUNTERS), "node", "per node counters").schema,
}


def plant_truth_schema() -> dict:
    """`/plant/truth`: n = number of legs; poses in the frames of conventions.md."""
    return object_schema(
        {
            "body_pose": vector(6, POSE, "body pose in W"),
            "body_twist": vector(6, TWIST, "body twist in W"),
            "body_accel_z": number("m/s^2", "body vertical acceleration"),
            "plate_poses": array(vector(6, POSE), None, "per leg: plate pose B in A"),
            "strut_lengths": array(vector(6, "m"), None, "per leg: true strut lengths"),
            "strut_forces": array(vector(6, "N"), None, "per leg: true strut forces"),
            "contact_normal_n": array(number("N"), None, "per leg: wheel normal contact force"),
            "contact_tangential_n": array(number("N"), None, "per leg: wheel tangential force"),
            "wheel_x_m": array(number("m"), None, "per leg: wheel contact x in W"),
            "distance_m": number("m", "distance travelled"),
            "drive_modes": array(array(integer(""), 6), None, "per leg, per strut: drive mode"),
        },
        title="plant ground truth",
    )


RUN_SUMMARY = object_schema({}, title="run summary (the metrics the run printed)", closed=False)
