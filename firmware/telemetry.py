"""The firmware's telemetry seam: declare a topic with its JSON Schema once, publish messages.

The firmware never knows where telemetry goes (the MCAP recorder in tools/, nothing, or memory in
tests). Schemas are plain JSON-Schema dicts, written with the small helpers below, because the
firmware must not import tools/. The helpers build only what Foxglove, Lichtblick and
PlotJuggler parse: objects with declared properties, arrays of numbers or of objects (no maps,
no nullable unions; firmware/topics.py).

Contract of `publish` (what lets the firmware keep its hot path allocation-free): a publisher
reuses the same message dict (and the arrays in it) tick after tick, but leaves a published message
unchanged until its tick has ended (`end_tick` returned); a sink may keep a reference until then
and no longer, so it consumes (serialises or copies) `msg` either at once or when the runtime
drains it after the tick (`BufferedTelemetry`: the lockstep runtime's way of keeping the log's
encoding out of the firmware's measured phases, as an MCU's telemetry task only fills a transmit
buffer). `t_ns` is the firmware's time base (`Clock.now_ns()`, sim time in lockstep), never a
performance counter.

`nondeterministic_fields` names top-level fields whose values depend on the machine (execution
times, overrun counts): a determinism check of two runs with the same seed skips them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from firmware.errors import FirmwareError


class TelemetryError(FirmwareError, LookupError):
    """A topic was published before it was declared, or declared twice with different schemas."""


@runtime_checkable
class Telemetry(Protocol):
    """Where firmware telemetry goes."""

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        """Announce `topic` with the JSON Schema of its messages (once, at boot)."""
        ...

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        """Send `msg` on `topic`, stamped `t_ns` (firmware time, ns); keep `msg` no longer than
        the end of the tick."""
        ...


# --- JSON-Schema helpers -------------------------------------------------------------------------


def integer(description: str = "") -> dict:
    """An integer field; put the unit in `description` (e.g. "ns")."""
    return _described({"type": "integer"}, description)


def number(description: str = "") -> dict:
    """A real-valued field; put the unit in `description` (e.g. "N", "rad")."""
    return _described({"type": "number"}, description)


def boolean(description: str = "") -> dict:
    """A true/false field."""
    return _described({"type": "boolean"}, description)


def string(description: str = "", enum: Sequence[str] | None = None) -> dict:
    """A string field, optionally restricted to `enum`."""
    s: dict[str, Any] = {"type": "string"}
    if enum is not None:
        s["enum"] = list(enum)
    return _described(s, description)


def array_of(item_schema: dict, length: int | None = None, description: str = "") -> dict:
    """An array of `item_schema`, of fixed `length` if given."""
    s: dict[str, Any] = {"type": "array", "items": item_schema}
    if length is not None:
        s["minItems"] = s["maxItems"] = length
    return _described(s, description)


def obj(description: str = "", **fields: dict) -> dict:
    """An object with exactly these fields, all required."""
    s = {
        "type": "object",
        "properties": dict(fields),
        "required": list(fields),
        "additionalProperties": False,
    }
    return _described(s, description)


def _described(schema: dict, description: str) -> dict:
    if description:
        schema["description"] = description
    return schema


# --- sinks ---------------------------------------------------------------------------------------


class NullTelemetry:
    """Drops everything (benchmarks, runs without a log)."""

    __slots__ = ()

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        """Accept and forget the declaration."""

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        """Drop the message."""


class BufferedTelemetry:
    """Holds the tick's messages (references, in publish order) until `drain()` hands them to
    `sink`; declarations go through at once.

    `publish` is one store into preallocated slots (grown only if a tick publishes more than
    `capacity` messages), so the firmware's telemetry task costs what filling its messages costs;
    the runtime calls `drain()` after `end_tick` (the publishers leave their messages unchanged
    until then: the contract above). Order and content reach `sink` as if published directly.
    """

    def __init__(self, sink: Telemetry, capacity: int = 64) -> None:
        self.sink = sink
        self._topics: list[str] = [""] * capacity
        self._stamps: list[int] = [0] * capacity
        self._msgs: list[dict | None] = [None] * capacity
        self._n = 0

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        """Forward the declaration now (the sink learns every topic before its first message)."""
        self.sink.declare(topic, schema, nondeterministic_fields)

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        """Keep a reference to `msg` until `drain()`."""
        n = self._n
        if n == len(self._msgs):
            self._topics.append(topic)
            self._stamps.append(t_ns)
            self._msgs.append(msg)
        else:
            self._topics[n] = topic
            self._stamps[n] = t_ns
            self._msgs[n] = msg
        self._n = n + 1

    @property
    def pending(self) -> int:
        """Messages held since the last `drain()`."""
        return self._n

    def drain(self) -> int:
        """Publish the held messages on `sink`, in publish order; returns how many."""
        n, self._n = self._n, 0
        sink, topics, stamps, msgs = self.sink, self._topics, self._stamps, self._msgs
        for i in range(n):
            sink.publish(topics[i], stamps[i], msgs[i])
            msgs[i] = None
        return n


class MemoryTelemetry:
    """Keeps every message as `(topic, t_ns, msg)` in `records`, for tests.

    Stricter than a sink needs to be, so tests catch publisher bugs: a topic must be declared
    before it is published, a redeclaration must repeat the same schema, nondeterministic fields
    must be top-level properties of the schema, and each message is copied through JSON (which
    also refuses values a JSON log could not hold, such as numpy integers).
    """

    def __init__(self) -> None:
        self.schemas: dict[str, dict] = {}
        self.nondeterministic: dict[str, tuple[str, ...]] = {}
        self.records: list[tuple[str, int, dict]] = []

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        """Record the schema; refuse a conflicting redeclaration or unknown nondet. fields."""
        fields = tuple(nondeterministic_fields)
        props = schema.get("properties", {})
        unknown = [f for f in fields if f not in props]
        if unknown:
            raise TelemetryError(
                f"topic '{topic}': nondeterministic field '{unknown[0]}' is not in its schema"
            )
        if topic in self.schemas and (
            self.schemas[topic] != schema or self.nondeterministic[topic] != fields
        ):
            raise TelemetryError(f"topic '{topic}' declared twice with different schemas")
        self.schemas[topic] = schema
        self.nondeterministic[topic] = fields

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        """Append a JSON copy of `msg` (publishers reuse their message dicts)."""
        if topic not in self.schemas:
            raise TelemetryError(f"topic '{topic}' published before it was declared")
        self.records.append((topic, t_ns, json.loads(json.dumps(msg))))

    def messages(self, topic: str) -> list[dict]:
        """The messages published on `topic`, in order."""
        return [m for t, _, m in self.records if t == topic]

    def stamps(self, topic: str) -> list[int]:
        """The `t_ns` stamps of the messages on `topic`, in order."""
        return [s for t, s, _ in self.records if t == topic]
