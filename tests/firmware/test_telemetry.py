"""firmware/telemetry.py: the schema helpers make valid JSON Schema; the sinks keep the contract."""

import jsonschema
import numpy as np
import pytest

from firmware.telemetry import (
    MemoryTelemetry,
    NullTelemetry,
    Telemetry,
    TelemetryError,
    array_of,
    integer,
    number,
    obj,
    string,
)

SCHEMA = obj(
    "test",
    t=integer("ns"),
    f=number("N"),
    name=string(enum=["a", "b"]),
    per=array_of(obj("one", name=string(), n=integer())),
    q=array_of(number("m"), 3),
)


def test_schema_helpers_build_a_valid_schema_that_accepts_and_refuses():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    good = {"t": 1, "f": 2.5, "name": "a", "per": [{"name": "x", "n": 1}], "q": [0.0, 1.0, 2.0]}
    jsonschema.validate(good, SCHEMA)
    for bad in (
        {**good, "t": 1.5},
        {**good, "name": "c"},
        {**good, "q": [0.0, 1.0]},
        {**good, "per": [{"name": "x", "n": "1"}]},
        {**good, "extra": 0},
        {k: v for k, v in good.items() if k != "f"},
    ):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, SCHEMA)
    assert SCHEMA["properties"]["t"]["description"] == "ns"


def test_memory_telemetry_copies_each_message():
    tm = MemoryTelemetry()
    tm.declare("/x", SCHEMA)
    msg = {"t": 1}
    tm.publish("/x", 10, msg)
    msg["t"] = 2  # publishers reuse their dicts
    tm.publish("/x", 20, msg)
    assert tm.messages("/x") == [{"t": 1}, {"t": 2}]
    assert tm.stamps("/x") == [10, 20]
    assert tm.records[0] == ("/x", 10, {"t": 1})


def test_memory_telemetry_refuses_undeclared_topics_and_non_json_values():
    tm = MemoryTelemetry()
    with pytest.raises(TelemetryError, match="before it was declared"):
        tm.publish("/nope", 0, {})
    tm.declare("/x", SCHEMA)
    with pytest.raises(TypeError):
        tm.publish("/x", 0, {"t": np.int64(3)})


def test_memory_telemetry_declarations():
    tm = MemoryTelemetry()
    tm.declare("/x", SCHEMA, ["f"])
    tm.declare("/x", SCHEMA, ["f"])  # the same again is fine
    assert tm.nondeterministic["/x"] == ("f",)
    with pytest.raises(TelemetryError, match="different schemas"):
        tm.declare("/x", obj(f=number()), ["f"])
    with pytest.raises(TelemetryError, match="'nope' is not in its schema"):
        tm.declare("/y", SCHEMA, ["nope"])
    with pytest.raises(TelemetryError, match="different schemas"):
        tm.declare("/x", SCHEMA, ["t"])


def test_null_telemetry_accepts_anything_and_both_sinks_satisfy_the_protocol():
    tm = NullTelemetry()
    tm.declare("/x", SCHEMA, ["t"])
    tm.publish("/undeclared", 0, {"anything": object()})
    assert isinstance(tm, Telemetry)
    assert isinstance(MemoryTelemetry(), Telemetry)
