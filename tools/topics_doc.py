"""docs/topics.md, generated from the very JSON Schemas the producers declare.

`python -m tools.topics_doc > docs/topics.md` rewrites it; `tests/tools/test_topics_doc.py` fails
when the file and the schemas disagree, so the topic list cannot drift from the code.
"""

from __future__ import annotations

import sys
from typing import Any

from tools.cycle_record import CYCLE_TOPIC
from tools.logtools.channels import deploy_channels, sim_channels
from tools.realtime_log import JITTER_TOPIC
from tools.truth import TRUTH_TOPIC

HEADER = """\
# Log topics

Generated from the producers' JSON Schemas by `python -m tools.topics_doc > docs/topics.md`
(a test keeps this file and the code in agreement). Every topic is a JSON channel with a JSON
Schema (draft 2020-12) that Foxglove, Lichtblick and PlotJuggler read without ROS. `log_time` is
sim time in integer ns (wall-clock time in a `wheelleg deploy` log, see docs/deploy.md). Units are
in each field's description; poses, twists and signs follow docs/conventions.md. Leg i = 0..3 =
LF, LH, RF, RH; n = number of legs. Fields marked *nondet.* depend on wall time (channel metadata
`wheelleg.nondeterministic`); `wheelleg log compare` ignores them. The 3D view's topics use
Foxglove's well-known protobuf schemas (see docs/logs.md) and are not listed field by field.
"""

# topic: (rate, producer)
TOPICS: dict[str, tuple[str, str]] = {
    "/can/<bus>": (
        "every frame (bus = leg0..leg3, body)",
        "the bus timeline's tap (both ends of every bus), `Recorder.frame`",
    ),
    "/fw/mode": ("each mode transition", "firmware mode machine (firmware/modes.py)"),
    "/fw/executive": ("each control cycle", "firmware executive (firmware/executive.py)"),
    "/fw/leg<i>/estimate": ("each control cycle", "firmware estimator (firmware/topics.py)"),
    "/fw/leg<i>/control": ("each control cycle", "firmware leg controller (firmware/topics.py)"),
    "/fw/imu": ("each control cycle (whole robot)", "firmware IMU driver + attitude filter"),
    "/fw/hal": ("every `supervisor.hal_telemetry_every` cycles", "firmware HAL counters"),
    TRUTH_TOPIC: ("each control cycle (simulation only)", "lockstep harness, plant ground truth"),
    "/run/summary": ("once, at the end", "the runner: the metrics the run printed"),
    JITTER_TOPIC: ("every N cycles (deploy only)", "real-time runner (tools/realtime_runner.py)"),
    CYCLE_TOPIC: ("each control cycle (deploy only)",
                  "the firmware's clock readings for replay (tools/cycle_record.py)"),
    "/tf/truth": ("`[scene] rate_hz` (simulation)", "3D view: `foxglove.FrameTransforms`, truth"),
    "/tf/estimate": ("`[scene] rate_hz`", "3D view: `foxglove.FrameTransforms`, firmware estimate"),
    "/scene/robot": ("`[scene] rate_hz` (simulation)", "3D view: `foxglove.SceneUpdate`"),
    "/scene/terrain": ("once (whole robot)", "3D view: `foxglove.SceneUpdate`"),
    "/log": ("each mode transition", "`foxglove.Log` (tools/foxglove/scene.py)"),
    "/view/attitude/truth": ("each control cycle (simulation)",
                             "plot degrees (tools/foxglove/derived.py), truth"),
    "/view/attitude/firmware": ("each control cycle (whole robot simulation)",
                                "plot degrees (tools/foxglove/derived.py), `/fw/imu`"),
    "/view/mode": ("`[scene] rate_hz` (simulation)",
                   "current mode for State Transitions (tools/foxglove/derived.py)"),
}


def _schemas() -> dict[str, tuple[dict, tuple[str, ...]]]:
    def generic(topic: str) -> str:
        for old, new in (("/leg0/", "/leg<i>/"), ("/can/leg0", "/can/<bus>")):
            topic = topic.replace(old, new)
        return topic

    out: dict[str, tuple[dict, tuple[str, ...]]] = {}
    for topic, c in {**sim_channels(1, True), **deploy_channels()}.items():
        if topic != "/can/body":
            out.setdefault(generic(topic), (c.schema, c.nondeterministic))
    out["/run/summary"] = ({"type": "object"}, ("run",))
    return out


def _type(s: dict[str, Any]) -> str:
    if "anyOf" in s:
        return " or ".join(_type(x) for x in s["anyOf"])
    t = s.get("type", "any")
    if isinstance(t, list):
        t = " or ".join(t)
    if t == "array":
        n = s.get("minItems")
        return f"{_type(s.get('items', {}))}[{n if n is not None else ''}]"
    if t == "object" and "additionalProperties" in s and not s.get("properties"):
        v = s["additionalProperties"]
        return f"map of {_type(v) if isinstance(v, dict) else 'any'}"
    return t


def _description(s: dict[str, Any]) -> str:
    if s.get("description"):
        return s["description"]
    return next((x["description"] for x in s.get("anyOf", []) if x.get("description")), "")


def render() -> str:
    lines = [HEADER, "| topic | rate | producer |", "|---|---|---|"]
    lines += [f"| `{t}` | {rate} | {prod} |" for t, (rate, prod) in TOPICS.items()]
    for topic, (schema, nondet) in _schemas().items():
        lines += ["", f"## `{topic}`", ""]
        if schema.get("description"):
            lines += [schema["description"], ""]
        props = schema.get("properties", {})
        if not props:
            lines.append("The scenario's metrics, each declared in the channel's schema when the "
                         "run ends; `run` holds the run's own timing figures.")
            continue
        lines += ["| field | type | description |", "|---|---|---|"]
        for name, s in props.items():
            mark = " *nondet.*" if name in nondet or "*" in nondet else ""
            lines += _rows(name, s, mark)
    return "\n".join(lines) + "\n"


def _rows(name: str, s: dict[str, Any], mark: str) -> list[str]:
    """The field's row, then one row per field of the objects it holds (``legs[].plate_pose``)."""
    out = [f"| `{name}` | {_type(s)} | {_description(s)}{mark} |"]
    inner, path = s, name
    if s.get("type") == "array" and isinstance(s.get("items"), dict):
        inner, path = s["items"], name + "[]"
    if inner.get("type") == "object":
        for sub, ss in (inner.get("properties") or {}).items():
            out += _rows(f"{path}.{sub}", ss, mark)
    return out


if __name__ == "__main__":
    sys.stdout.write(render())
