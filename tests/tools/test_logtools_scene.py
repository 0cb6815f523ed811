"""The 3D view in a real whole-robot log: the frame tree, the struts, the mode log."""

from __future__ import annotations

import math

import foxglove.messages as fm
import numpy as np
import pytest

from tools.foxglove.scene import quaternion, rotation
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.protobuf import decoder
from tools.logtools.reader import open_log


@pytest.fixture(scope="module")
def bumps(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene") / "sb.mcap"
    return run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.1, out=out)).log_path


def _last(log, topic):
    msgs = [m for _, _, m in log.decoded([topic])]
    assert msgs, topic
    return msgs


def test_truth_frames_form_world_body_leg_plate_wheel(bumps):
    with open_log(bumps) as log:
        tf = _last(log, "/tf/truth")[-1]["transforms"]
        truth = _last(log, "/plant/truth")
    edges = {(t["parent_frame_id"], t["child_frame_id"]) for t in tf}
    want = {("world", "body")}
    for i in range(4):
        want |= {("body", f"leg{i}"), (f"leg{i}", f"leg{i}/plate"),
                 (f"leg{i}/plate", f"leg{i}/wheel")}
    assert edges == want
    body = next(t for t in tf if t["child_frame_id"] == "body")
    # the last transform is the truth of its own cycle: find that truth message
    match = [m for m in truth if math.isclose(m["body_pose"][2], body["translation"]["z"])]
    assert match, "the body transform is not a logged truth pose"


def test_estimate_frames_hang_off_the_body(bumps):
    with open_log(bumps) as log:
        tf = _last(log, "/tf/estimate")[-1]["transforms"]
    assert {t["child_frame_id"] for t in tf} == {
        f"est/leg{i}{s}" for i in range(4) for s in ("", "/plate", "/wheel")
    }


def test_scene_has_body_24_struts_4_wheels_and_terrain(bumps):
    with open_log(bumps) as log:
        ents = _last(log, "/scene/robot")[-1]["entities"]
        terrain = _last(log, "/scene/terrain")
        modes = _last(log, "/log")
        fw_modes = _last(log, "/fw/mode")
    ids = {e["id"] for e in ents}
    assert {"body"} | {f"leg{i}/{k}" for i in range(4) for k in ("struts", "wheel")} <= ids
    struts = [e for e in ents if e["id"].endswith("/struts")]
    assert sum(len(e["lines"][0]["points"]) for e in struts) == 2 * 24
    assert len(terrain) == 1 and len(terrain[0]["entities"][0]["lines"]) == 2
    assert [m["message"].split(":")[0] for m in modes if m["message"].startswith("mode")] == [
        f"mode {m['previous'] or '-'} -> {m['mode']}" for m in fw_modes
    ]


def test_quaternion_matches_the_rotation_matrix():
    sc = fm.FrameTransforms.get_schema()
    decode = decoder(sc.name, sc.data)
    rng = np.random.default_rng(0)
    for r, p, y in rng.uniform(-1.2, 1.2, (20, 3)):
        tf = fm.FrameTransform(parent_frame_id="a", child_frame_id="b",
                               rotation=quaternion(r, p, y))
        q = decode(fm.FrameTransforms(transforms=[tf]).encode())["transforms"][0]["rotation"]
        x, yy, z, w = (q.get(k, 0.0) for k in ("x", "y", "z", "w"))
        m = np.array([
            [1 - 2 * (yy * yy + z * z), 2 * (x * yy - z * w), 2 * (x * z + yy * w)],
            [2 * (x * yy + z * w), 1 - 2 * (x * x + z * z), 2 * (yy * z - x * w)],
            [2 * (x * z - yy * w), 2 * (yy * z + x * w), 1 - 2 * (x * x + yy * yy)],
        ])
        np.testing.assert_allclose(m, rotation(r, p, y), atol=1e-12)


def test_invalid_estimate_and_fallback_are_warnings_once_per_change(tmp_path):
    from plant.params import load_robot
    from tools.foxglove.record import attach_scene
    from tools.foxglove.scene import RobotShape
    from tools.recorder import Recorder

    path = tmp_path / "w.mcap"
    with Recorder(path, metadata={}) as rec:
        attach_scene(rec, RobotShape.from_plant(load_robot(), 1))
        rec.declare("/fw/leg0/estimate", {"type": "object", "properties": {}})
        rec.declare("/fw/leg0/control", {"type": "object", "properties": {}})
        pose = [0.0] * 6
        for k, (valid, fallback) in enumerate([(True, False), (False, False), (False, True),
                                               (False, True), (True, False)]):
            rec.publish("/fw/leg0/estimate", k, {"pose": pose, "valid": valid,
                                                 "fk_status": "singular"})
            rec.publish("/fw/leg0/control", k, {"fallback": fallback})
    with open_log(path) as log:
        logs = [(m["level"], m["message"]) for _, _, m in log.decoded(["/log"])]
    assert logs == [
        ("WARNING", "leg 0: estimate invalid (singular)"),
        ("WARNING", "leg 0: fallback command in use"),
        ("WARNING", "leg 0: estimate valid again"),
        ("WARNING", "leg 0: controller command again"),
    ]


def test_attitude_channels_are_the_source_angles_in_degrees(bumps):
    with open_log(bumps) as log:
        got = {t: [(ch_t, m) for ch, ch_t, m in log.decoded([t])]
               for t in ("/view/attitude/truth", "/view/attitude/firmware",
                         "/plant/truth", "/fw/imu")}
    pairs = (("/view/attitude/truth", "/plant/truth", lambda m: m["body_pose"][3:5]),
             ("/view/attitude/firmware", "/fw/imu", lambda m: (m["roll"], m["pitch"])))
    epoch = got["/plant/truth"][0][0] - got["/plant/truth"][0][1]["t_ns"]
    for view, source, angles in pairs:
        assert len(got[view]) == len(got[source]) > 10, view
        for (tv, v), (ts, s) in zip(got[view], got[source], strict=True):
            roll, pitch = angles(s)
            assert tv == ts == v["t_ns"] + epoch
            assert v["roll_deg"] == pytest.approx(math.degrees(roll), abs=1e-12)
            assert v["pitch_deg"] == pytest.approx(math.degrees(pitch), abs=1e-12)
    assert any(v["pitch_deg"] != 0.0 for _, v in got["/view/attitude/truth"])  # not all zero


def test_a_rig_log_has_no_firmware_attitude(tmp_path):
    path = run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.03,
                                   out=tmp_path / "rig.mcap")).log_path
    with open_log(path) as log:
        topics = log.topics()
    assert "/view/attitude/truth" in topics and "/view/attitude/firmware" not in topics


def test_mode_view_holds_the_current_mode_at_the_scene_rate(bumps):
    with open_log(bumps) as log:
        view = [(t, m["mode"]) for _, t, m in log.decoded(["/view/mode"])]
        changes = [(t, m["mode"]) for _, t, m in log.decoded(["/fw/mode"])]
        truth_t = [t for _, t, _ in log.decoded(["/plant/truth"])]
    assert len(view) >= 3 and {m for _, m in view} >= {"WAIT_SENSORS", "STANDBY"}
    for t, mode in view:  # the last transition at or before t
        assert mode == [m for tc, m in changes if tc <= t][-1]
    for tc, mode in changes[1:]:  # a transition shows at the next truth message
        first_after = next(t for t in truth_t if t >= tc)
        assert (first_after, mode) in view
    gaps = np.diff([t for t, _ in view])
    assert gaps.max() <= 50_000_000 + 3_000_000  # [scene] rate_hz 20, plus a control cycle
