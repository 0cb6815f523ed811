"""Body roll and pitch in degrees, for the viewers' plots: the log's edge, units in the names.

Lichtblick's time plot applies only its own math modifiers (``abs``, ``sin``, ``sqrt``, …):
``.@degrees`` is not one of them, so a path ending in it plots the radians unchanged under a
degrees title. These channels carry the degrees themselves, so the layout's attitude plot reads
the same numbers in Foxglove and Lichtblick. They are written from what the recorder already
sees: ``/plant/truth`` (body pose, paper Eq. 1 angles) and ``/fw/imu`` (the firmware's
complementary filter), on the same cycle and at the same sim time as their source.
"""

from __future__ import annotations

import math
from typing import Any

from firmware.telemetry import integer, number, obj
from firmware.topics import IMU_TOPIC
from tools.truth import TRUTH_TOPIC

ATTITUDE_TRUTH = "/view/attitude/truth"
ATTITUDE_FIRMWARE = "/view/attitude/firmware"
_ROLL, _PITCH = 3, 4  # in a pose (x, y, z, roll, pitch, yaw)


def attitude_schema(source: str) -> dict:
    """JSON Schema of one attitude channel; `source` says where the angles come from."""
    return obj(
        f"body attitude in degrees, from {source}",
        t_ns=integer("sim time of the source message [ns]"),
        roll_deg=number("roll about x [deg]"),
        pitch_deg=number("pitch about y [deg]"),
    )


def attitude_channels(use_imu: bool) -> dict[str, dict]:
    """Topic -> schema of the attitude channels a simulation log holds."""
    out = {ATTITUDE_TRUTH: attitude_schema(f"{TRUTH_TOPIC} body_pose")}
    if use_imu:
        out[ATTITUDE_FIRMWARE] = attitude_schema(f"{IMU_TOPIC} roll, pitch")
    return out


def attach_attitude(recorder: Any) -> None:
    """Write the attitude channels whenever their source topic is published on `recorder`; the
    firmware's channel is registered with its first IMU message (a rig has none)."""
    schemas = attitude_channels(use_imu=True)
    truth_cid = recorder.channel(ATTITUDE_TRUTH, schemas[ATTITUDE_TRUTH])
    fw_cid: list[int] = []

    def on_truth(t_ns: int, msg: dict) -> None:
        pose = msg["body_pose"]
        recorder.write(truth_cid, t_ns, {"t_ns": t_ns, "roll_deg": math.degrees(pose[_ROLL]),
                                         "pitch_deg": math.degrees(pose[_PITCH])})

    def on_imu(t_ns: int, msg: dict) -> None:
        if not fw_cid:
            fw_cid.append(recorder.channel(ATTITUDE_FIRMWARE, schemas[ATTITUDE_FIRMWARE]))
        recorder.write(fw_cid[0], t_ns, {"t_ns": t_ns, "roll_deg": math.degrees(msg["roll"]),
                                         "pitch_deg": math.degrees(msg["pitch"])})

    recorder.observe(TRUTH_TOPIC, on_truth)
    recorder.observe(IMU_TOPIC, on_imu)
