"""Derived channels for the viewer's panels: what the log's own channels do not give them.

- ``/view/attitude/truth``, ``/view/attitude/firmware``: body roll and pitch in degrees (the
  log's edge, units in the names), every cycle. Lichtblick's time plot applies only its own math
  modifiers (``abs``, ``sin``, ``sqrt``, …): ``.@degrees`` is not one of them, so a path ending
  in it plots the radians unchanged under a degrees title. From ``/plant/truth`` (body pose,
  paper Eq. 1 angles) and ``/fw/imu`` (the firmware's complementary filter), at their sim time.
- ``/view/mode``: the firmware's current mode at the 3D view's rate. The State Transitions panel
  draws a state only where a message is, and ``/fw/mode`` has one per transition, so the mode a
  run stays in would not show.
"""

from __future__ import annotations

import math
from typing import Any

from firmware.modes import TOPIC as MODE_TOPIC
from firmware.modes import mode_schema
from firmware.telemetry import integer, number, obj
from firmware.topics import IMU_TOPIC
from tools.truth import TRUTH_TOPIC

ATTITUDE_TRUTH = "/view/attitude/truth"
ATTITUDE_FIRMWARE = "/view/attitude/firmware"
MODE_VIEW = "/view/mode"
_ROLL, _PITCH = 3, 4  # in a pose (x, y, z, roll, pitch, yaw)


def attitude_schema(source: str) -> dict:
    """JSON Schema of one attitude channel; `source` says where the angles come from."""
    return obj(
        f"body attitude in degrees, from {source}",
        t_ns=integer("sim time of the source message [ns]"),
        roll_deg=number("roll about x [deg]"),
        pitch_deg=number("pitch about y [deg]"),
    )


def mode_view_schema() -> dict:
    """JSON Schema of `/view/mode`: the mode field of the firmware's own mode message."""
    return obj("the firmware's current mode, at a steady rate",
               mode=mode_schema()["properties"]["mode"])


def derived_channels(use_imu: bool) -> dict[str, dict]:
    """Topic -> schema of the derived channels a simulation log holds."""
    out = {ATTITUDE_TRUTH: attitude_schema(f"{TRUTH_TOPIC} body_pose"),
           MODE_VIEW: mode_view_schema()}
    if use_imu:
        out[ATTITUDE_FIRMWARE] = attitude_schema(f"{IMU_TOPIC} roll, pitch")
    return out


def attach_derived(recorder: Any, mode_step_ns: int) -> None:
    """Write the derived channels whenever their source topic is published on `recorder`: the
    mode every `mode_step_ns` of sim time and at the first truth message after a transition; the
    firmware's attitude channel is registered with its first IMU message (a rig has none)."""
    schemas = derived_channels(use_imu=True)
    truth_cid = recorder.channel(ATTITUDE_TRUTH, schemas[ATTITUDE_TRUTH])
    mode_cid = recorder.channel(MODE_VIEW, schemas[MODE_VIEW])
    fw_cid: list[int] = []
    mode: dict[str, str] = {}
    due = [0]

    def on_truth(t_ns: int, msg: dict) -> None:
        pose = msg["body_pose"]
        recorder.write(truth_cid, t_ns, {"t_ns": t_ns, "roll_deg": math.degrees(pose[_ROLL]),
                                         "pitch_deg": math.degrees(pose[_PITCH])})
        if t_ns >= due[0] and mode:
            due[0] = (t_ns // mode_step_ns + 1) * mode_step_ns
            recorder.write(mode_cid, t_ns, mode)

    def on_imu(t_ns: int, msg: dict) -> None:
        if not fw_cid:
            fw_cid.append(recorder.channel(ATTITUDE_FIRMWARE, schemas[ATTITUDE_FIRMWARE]))
        recorder.write(fw_cid[0], t_ns, {"t_ns": t_ns, "roll_deg": math.degrees(msg["roll"]),
                                         "pitch_deg": math.degrees(msg["pitch"])})

    def on_mode(t_ns: int, msg: dict) -> None:
        mode["mode"] = msg["mode"]
        due[0] = 0  # the next truth message shows the new mode (within a cycle)

    recorder.observe(TRUTH_TOPIC, on_truth)
    recorder.observe(IMU_TOPIC, on_imu)
    recorder.observe(MODE_TOPIC, on_mode)
