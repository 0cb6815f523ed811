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


# --- BufferedTelemetry: held until the tick ends, then forwarded in order -------------------------


def test_buffered_telemetry_forwards_on_drain_in_publish_order_and_grows_past_capacity():
    from firmware.telemetry import BufferedTelemetry

    mem = MemoryTelemetry()
    buf = BufferedTelemetry(mem, capacity=2)
    buf.declare("/a", SCHEMA)
    assert "/a" in mem.schemas  # declarations go through at once
    msgs = [{"t": i, "f": 0.0, "name": "a", "per": [], "q": [0.0, 1.0, 2.0]} for i in range(5)]
    for i, m in enumerate(msgs):
        buf.publish("/a", 10 * i, m)
    assert mem.records == [] and buf.pending == 5
    assert buf.drain() == 5 and buf.pending == 0
    assert mem.stamps("/a") == [0, 10, 20, 30, 40]
    assert [m["t"] for m in mem.messages("/a")] == [0, 1, 2, 3, 4]
    assert buf.drain() == 0 and len(mem.records) == 5  # nothing twice
    buf.publish("/a", 50, msgs[0])
    buf.drain()
    assert mem.stamps("/a")[-1] == 50


def test_the_executive_leaves_its_message_as_published_until_the_next_tick():
    """A sink that holds /fw/executive until after end_tick sees the tick's execution times."""
    from firmware.clock import SimClock
    from firmware.executive import TOPIC, Executive, Task
    from firmware.telemetry import BufferedTelemetry

    class Perf:
        t = 0

        def __call__(self):
            Perf.t += 1000
            return Perf.t

    mem = MemoryTelemetry()
    buf = BufferedTelemetry(mem)
    clock = SimClock(0, perf=Perf())
    ex = Executive([Task("work", "compute", 1, 0, 100_000, lambda k, t: None)], 3_000_000,
                   clock, buf)
    for k in range(3):
        clock.set(k * 3_000_000)
        for phase in ("sync", "compute", "write"):
            ex.run_phase(phase)
        ex.end_tick()
        buf.drain()
    assert [m["tasks"][0]["exec_ns"] for m in mem.messages(TOPIC)] == [1000, 1000, 1000]


def test_two_mode_changes_in_one_tick_reach_a_holding_sink_as_two_messages():
    from firmware.clock import SimClock
    from firmware.modes import TOPIC, Mode, ModeMachine
    from firmware.telemetry import BufferedTelemetry

    mem = MemoryTelemetry()
    buf = BufferedTelemetry(mem)
    m = ModeMachine(SimClock(0), buf)
    m.request(Mode.WAIT_SENSORS, "boot complete")
    m.fault("test fault")
    buf.drain()
    assert [(x["previous"], x["mode"]) for x in mem.messages(TOPIC)] == [
        ("NONE", "BOOT"), ("BOOT", "WAIT_SENSORS"), ("WAIT_SENSORS", "FAULT")]
