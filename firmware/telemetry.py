"""The firmware's telemetry seam: declare a topic with its JSON Schema once, publish messages.

The firmware never knows where telemetry goes (the MCAP recorder in tools/, nothing, or memory in
tests). Schemas are plain JSON-Schema dicts, written with the small helpers below, because the
firmware must not import tools/. The helpers build only what Foxglove, Lichtblick and
PlotJuggler parse: objects with declared properties, arrays of numbers or of objects (no maps,
no nullable unions; firmware/topics.py).

Contract of `publish` (what lets the firmware keep its hot path allocation-free): a publisher may
reuse and mutate the same message dict on every call, so a sink must consume (serialize or copy)
`msg` before returning and never keep a reference to it. `t_ns` is the firmware's time base
(`Clock.now_ns()`, sim time in lockstep), never a performance counter.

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
        """Send `msg` on `topic`, stamped `t_ns` (firmware time, ns). Must not keep `msg`."""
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
