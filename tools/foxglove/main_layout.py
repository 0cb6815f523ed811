"""The Foxglove layout of the main job (tools/foxglove/layout.json), built from the topics.

3D view following the body; body pitch and roll in degrees; the four wheels' support forces
with their targets; the 24 strut forces; the firmware's mode as state transitions; the log.
`python -m tools.foxglove.main_layout > tools/foxglove/layout.json` rewrites the shipped file; a
test keeps both equal and checks every message path against the channels' schemas.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from tools.foxglove.derived import ATTITUDE_FIRMWARE, ATTITUDE_TRUTH, MODE_VIEW
from tools.foxglove.scene import (
    LOG,
    SCENE_ROBOT,
    SCENE_TERRAIN,
    TF_ESTIMATE,
    TF_TRUTH,
    estimate_frames,
)
from tools.scenarios.speed_bumps import LEG_NAMES as LEGS
from tools.truth import TRUTH_TOPIC

LAYOUT_PATH = Path(__file__).with_name("layout.json")


def _series(path: str, label: str) -> dict[str, Any]:
    return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}


def _plot(title: str, series: list[dict[str, Any]], legend: bool = True) -> dict[str, Any]:
    """A time plot; `legend` False folds the legend away (24 names would cover the curves)."""
    return {"title": title, "paths": series, "showLegend": legend, "legendDisplay": "floating",
            "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True}


def layout() -> dict[str, Any]:
    """The layout document (Foxglove's layout JSON: panel configs and their mosaic)."""
    att = _plot("body attitude [deg]", [
        _series(f"{ATTITUDE_TRUTH}.pitch_deg", "pitch (truth)"),
        _series(f"{ATTITUDE_TRUTH}.roll_deg", "roll (truth)"),
        _series(f"{ATTITUDE_FIRMWARE}.pitch_deg", "pitch (firmware)"),
        _series(f"{ATTITUDE_FIRMWARE}.roll_deg", "roll (firmware)"),
    ])
    support = _plot("support forces [N]", [
        s for i, name in enumerate(LEGS) for s in (
            _series(f"{TRUTH_TOPIC}.support_n[{i}]", f"{name} support"),
            _series(f"/fw/leg{i}/control.f_target", f"{name} target"),
        )
    ])
    struts = _plot("strut forces [N]", [
        _series(f"{TRUTH_TOPIC}.legs[{i}].strut_forces[{j}]", f"{name} strut {j + 1}")
        for i, name in enumerate(LEGS) for j in range(6)
    ], legend=False)
    three_d = {
        "followTf": "body", "followMode": "follow-position",
        "cameraState": {"distance": 4.0, "perspective": True, "phi": 60, "thetaOffset": 45,
                        "targetOffset": [0, 0, 0], "fovy": 45, "near": 0.01, "far": 500},
        # labels off (six frames a leg); the transform history preloaded so a seek shows the
        # robot where it was
        "scene": {"enableStats": False,
                  "transforms": {"showLabel": False, "enablePreloading": True}},
        "transforms": {f"frame:{f}": {"visible": False} for f in estimate_frames(len(LEGS))},
        "topics": {t: {"visible": True} for t in (SCENE_ROBOT, SCENE_TERRAIN, TF_TRUTH)}
        | {TF_ESTIMATE: {"visible": False}},
    }
    modes = {"paths": [{"value": f"{MODE_VIEW}.mode", "timestampMethod": "receiveTime",
                        "label": "firmware mode"}], "isSynced": True}
    log = {"searchTerms": [], "minLogLevel": 1, "topicToRender": LOG}
    return {
        "configById": {
            "3D!robot": three_d, "Plot!attitude": att, "Plot!support": support,
            "Plot!struts": struts, "StateTransitions!mode": modes, "RosOut!log": log,
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row", "splitPercentage": 45,
            "first": {"direction": "column", "first": "3D!robot", "splitPercentage": 70,
                      "second": "RosOut!log"},
            "second": {
                "direction": "column", "splitPercentage": 25, "first": "Plot!attitude",
                "second": {"direction": "column", "splitPercentage": 40, "first": "Plot!support",
                           "second": {"direction": "column", "splitPercentage": 70,
                                      "first": "Plot!struts", "second": "StateTransitions!mode"}},
            },
        },
    }


def render() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
