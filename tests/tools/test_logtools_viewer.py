"""Every channel of every scenario's log loads in the viewers; every message fits its schema."""

from __future__ import annotations

import jsonschema
import pytest

from tools.foxglove.main_layout import layout
from tools.foxglove.scene import CHANNEL_TYPES
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.channels import deploy_channels, sim_channels
from tools.logtools.reader import open_log
from tools.logtools.schema import array, nested, number, object_schema, vector
from tools.logtools.viewer_rules import layout_problems, viewer_problems
from tools.scenarios import SCENARIOS

GOOD = object_schema({"p": vector(6, "m"), "legs": array(nested({"f": number("N")}))})


def test_a_viewer_safe_schema_has_no_problems():
    assert viewer_problems(GOOD) == []


@pytest.mark.parametrize(
    ("field", "why"),
    [
        ({"type": ["number", "null"]}, "one type string"),
        ({"anyOf": [{"type": "string"}, {"type": "null"}]}, "'anyOf' is not read"),
        ({"type": "object", "additionalProperties": {"type": "number"}}, "declare its properties"),
        ({"type": "object", "properties": {}, "additionalProperties": True}, "a map"),
        ({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}, "nested"),
        ({"type": "array"}, "one 'items' schema"),
        ({}, "one type string"),
        ({"type": "null"}, "unsupported type"),
        ({"type": "string", "contentEncoding": "hex"}, "contentEncoding"),
        ({"oneOf": [{"const": "a"}]}, "number consts"),
    ],
)
def test_each_rule_is_reported_with_the_field_path(field, why):
    schema = {"type": "object", "properties": {"ok": {"type": "number"}, "bad": field}}
    problems = viewer_problems(schema)
    assert problems and all(p.startswith("bad") for p in problems)
    assert any(why in p for p in problems), problems


def test_the_shipped_layout_has_nothing_the_viewer_ignores():
    assert layout_problems(layout()) == []


@pytest.mark.parametrize(
    ("panel", "why"),
    [  # what the real viewer ignored in an earlier layout (plotted radians, drew frame labels)
        ({"paths": [{"value": "/plant/truth.body_pose[4].@degrees"}]}, "'@degrees'"),
        ({"transforms": {"showLabel": False}}, "scene.transforms"),
        ({"scene": {"transforms": {"showLabels": False}}}, "not a transforms setting"),
    ],
)
def test_layout_settings_the_viewer_ignores_are_reported(panel, why):
    problems = layout_problems({"configById": {"3D!x": panel}})
    assert len(problems) == 1 and why in problems[0] and problems[0].startswith("3D!x")


def test_layout_settings_the_viewer_reads_pass():
    ok = {"paths": [{"value": "/a.b[0].@abs"}, {"value": "/a.b.@derivative"}, {"value": "/a.b"}],
          "transforms": {"frame:est/leg0": {"visible": False}},
          "scene": {"transforms": {"showLabel": False, "enablePreloading": True}}}
    assert layout_problems({"configById": {"3D!x": ok}}) == []


def test_a_root_that_is_not_an_object_is_refused():
    assert viewer_problems({"type": "array", "items": {"type": "number"}})


def _channel_problems(specs) -> dict[str, list[str]]:
    return {t: p for t, c in specs.items() if (p := viewer_problems(c.schema))}


def test_every_declared_channel_is_viewer_safe():
    problems = _channel_problems({**sim_channels(4, True), **deploy_channels()})
    assert not problems, problems


@pytest.fixture(scope="module")
def scenario_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    out = {}
    for name in SCENARIOS:
        res = run_scenario(RunRequest(scenario=name, duration_s=0.06, out=d / f"{name}.mcap"))
        out[name] = res.log_path
    return out


def test_every_channel_of_every_scenario_log_loads_and_every_message_fits(scenario_logs):
    bad: dict[str, list[str]] = {}
    for name, path in scenario_logs.items():
        with open_log(path) as log:
            topics = log.topics()
            assert {"/plant/truth", "/run/summary", "/fw/mode"} <= set(topics)
            json_topics = {t: c for t, c in topics.items() if c.encoding == "json"}
            assert {"/tf/truth", "/scene/robot", "/log"} <= set(topics) - set(json_topics)
            assert set(topics) - set(json_topics) <= set(CHANNEL_TYPES)
            for topic, ch in json_topics.items():
                if p := viewer_problems(ch.schema):
                    bad[f"{name} {topic}"] = p
            validators = {
                t: jsonschema.Draft202012Validator(c.schema) for t, c in json_topics.items()
            }
            counts = dict.fromkeys(topics, 0)
            for ch, _, msg in log.decoded(None):  # protobuf channels: decoding is the check
                counts[ch.topic] += 1
                if ch.topic not in validators:
                    continue
                err = jsonschema.exceptions.best_match(validators[ch.topic].iter_errors(msg))
                if err is not None:
                    bad.setdefault(f"{name} {ch.topic} message", []).append(err.message)
            assert all(counts.values()), counts
    assert not bad, bad
