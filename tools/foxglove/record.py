"""Wire the viewer's channels into a recorder: the 3D view and the derived channels watch the
truth, IMU, estimate and mode topics go by."""

from __future__ import annotations

from typing import Any

from tools.foxglove.derived import attach_derived
from tools.foxglove.scene import (
    CHANNEL_TYPES,
    LOG,
    SCENE_ROBOT,
    SCENE_TERRAIN,
    TF_ESTIMATE,
    TF_TRUTH,
    RobotScene,
    RobotShape,
)
from tools.truth import TRUTH_TOPIC


def foxglove_channel(recorder: Any, topic: str) -> int:
    """Register `topic` with its Foxglove well-known schema, encoded as the SDK encodes it."""
    sc = CHANNEL_TYPES[topic].get_schema()
    return recorder.binary_channel(topic, sc.name, sc.encoding, sc.data, "protobuf")


def attach_scene(recorder: Any, shape: RobotShape) -> RobotScene:
    """Add the 3D view's and the derived channels to `recorder` (before the firmware
    boots, for its first mode record); from then on they are written from what is published on
    the watched topics."""
    scene = RobotScene(shape)
    cid = {
        t: foxglove_channel(recorder, t)
        for t in CHANNEL_TYPES
        if t != SCENE_TERRAIN or shape.terrain is not None
    }
    epoch = recorder.sim_epoch_ns
    due = [0]
    terrain_done = [False]

    def on_truth(t_ns: int, msg: dict) -> None:
        if t_ns < due[0]:
            return
        due[0] = (t_ns // scene.step_ns + 1) * scene.step_ns
        t_log = t_ns + epoch
        if not terrain_done[0]:
            terrain_done[0] = True
            ter = scene.terrain(t_log)
            if ter is not None:
                recorder.write_encoded(cid[SCENE_TERRAIN], t_ns, ter.encode())
        recorder.write_encoded(cid[TF_TRUTH], t_ns, scene.truth_transforms(t_log, msg).encode())
        est = scene.estimate_transforms(t_log)
        if est is not None:
            recorder.write_encoded(cid[TF_ESTIMATE], t_ns, est.encode())
        recorder.write_encoded(cid[SCENE_ROBOT], t_ns, scene.robot(t_log, msg).encode())

    def on_mode(t_ns: int, msg: dict) -> None:
        recorder.write_encoded(cid[LOG], t_ns, scene.mode_log(t_ns + epoch, msg).encode())

    state: dict[tuple[int, str], bool] = {}

    def flag(t_ns: int, leg: int, name: str, on: bool, text_on: str, text_off: str) -> None:
        """A warning when a leg's flag changes (not every cycle it stays so)."""
        if state.get((leg, name), False) != on:
            state[leg, name] = on
            text = f"leg {leg}: {text_on if on else text_off}"
            recorder.write_encoded(cid[LOG], t_ns, scene.warning_log(t_ns + epoch, text).encode())

    def on_estimate(t_ns: int, msg: dict, i: int) -> None:
        scene.set_estimate(i, msg["pose"])
        flag(t_ns, i, "invalid", not msg["valid"], f"estimate invalid ({msg['fk_status']})",
             "estimate valid again")

    def on_control(t_ns: int, msg: dict, i: int) -> None:
        flag(t_ns, i, "fallback", bool(msg["fallback"]), "fallback command in use",
             "controller command again")

    attach_derived(recorder, scene.step_ns)
    recorder.observe(TRUTH_TOPIC, on_truth)
    recorder.observe("/fw/mode", on_mode)
    for i in range(len(shape.leg_offsets)):
        recorder.observe(f"/fw/leg{i}/estimate", lambda t, m, i=i: on_estimate(t, m, i))
        recorder.observe(f"/fw/leg{i}/control", lambda t, m, i=i: on_control(t, m, i))
    return scene


def scene_shape(setup: Any, plant_params: Any, n_legs: int) -> RobotShape:
    """The shape of a scenario's plant (the rig: one leg, no terrain)."""
    terrain = None
    if setup.plant != "rig":
        from plant.terrain import load_terrain

        terrain = load_terrain(setup.terrain)
    return RobotShape.from_plant(plant_params, n_legs, terrain)
