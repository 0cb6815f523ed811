"""One-line JSON Schema field declarations for log topics (JSON Schema draft 2020-12).

A producer declares its message as ``object_schema({"pose": vector(6, "m, m, m, rad, rad, rad"),
...})``; every field carries its unit in ``description`` so Foxglove/Lichtblick/PlotJuggler users
and `wheelleg log info` see it. Every shape here is one the viewers parse
(`tools.logtools.viewer_rules`): one type per field, objects with declared properties, arrays of
numbers or of objects. JSON has no NaN: the recorder writes NaN/inf as ``null``, which a message
validator reports against a ``number`` field (a NaN in a log is a finding, not a format).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

DIALECT = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True)
class FieldSpec:
    """The JSON Schema of one field (build it with the functions below, not by hand)."""

    schema: Mapping[str, Any]
    shape: str = ""  # "[6]", "[n][6]", "{task}" — for listings such as "topic has fields: ..."


def _desc(schema: dict[str, Any], unit: str, description: str) -> dict[str, Any]:
    text = ", ".join(p for p in (description, f"[{unit}]" if unit else "") if p)
    if text:
        schema["description"] = text
    return schema


def number(unit: str, description: str = "") -> FieldSpec:
    """A real number in SI `unit`."""
    return FieldSpec(_desc({"type": "number"}, unit, description))


def integer(unit: str = "", description: str = "", *, minimum: int | None = None) -> FieldSpec:
    """An integer (counts, ids, ns)."""
    s: dict[str, Any] = {"type": "integer"}
    if minimum is not None:
        s["minimum"] = minimum
    return FieldSpec(_desc(s, unit, description))


def string(
    description: str = "", *, enum: Sequence[str] | None = None, pattern: str = ""
) -> FieldSpec:
    """A string, optionally one of `enum` or matching the regular expression `pattern`."""
    s: dict[str, Any] = {"type": "string"}
    if enum is not None:
        s["enum"] = list(enum)
    if pattern:
        s["pattern"] = pattern
    return FieldSpec(_desc(s, "", description))


def boolean(description: str = "") -> FieldSpec:
    """true/false."""
    return FieldSpec(_desc({"type": "boolean"}, "", description))


def vector(length: int, unit: str, description: str = "") -> FieldSpec:
    """A fixed-length array of real numbers (a pose, a twist, six strut lengths)."""
    item = {"type": "number"}
    s = {"type": "array", "items": item, "minItems": length, "maxItems": length}
    return FieldSpec(_desc(s, unit, description), f"[{length}]")


def array(item: FieldSpec, length: int | None = None, description: str = "") -> FieldSpec:
    """An array of `item` (fixed `length` if given), a scalar or an object: one object per leg."""
    if item.schema.get("type") == "array":
        raise ValueError("an array of arrays does not load in the viewers: use objects")
    s: dict[str, Any] = {"type": "array", "items": dict(item.schema)}
    if length is not None:
        s["minItems"] = s["maxItems"] = length
    n = "n" if length is None else str(length)
    return FieldSpec(_desc(s, "", description), f"[{n}]{item.shape}")


def nested(fields: Mapping[str, FieldSpec], description: str = "") -> FieldSpec:
    """A nested object with exactly these fields."""
    return FieldSpec(_desc(_object(fields), "", description), "{" + ",".join(fields) + "}")


def schema_of(value: Any, description: str = "") -> FieldSpec:
    """The schema of a JSON value built at run time (e.g. a run's metrics): every key declared.

    ``None`` (a metric not defined for this run) is typed as a number: the viewers need one type.
    """
    if isinstance(value, bool):
        return boolean(description)
    if isinstance(value, int):
        return integer("", description)
    if value is None or isinstance(value, float):
        return number("", description)
    if isinstance(value, str):
        return string(description)
    if isinstance(value, Mapping):
        return nested({str(k): schema_of(v) for k, v in value.items()}, description)
    if isinstance(value, list | tuple):
        kinds = {type(v) for v in value}
        if not value or kinds <= {int, float, type(None)}:
            return array(number(""), None, description)
        return array(schema_of(value[0]), None, description)
    raise ValueError(f"cannot describe a value of type {type(value).__name__} in a schema")


def _object(fields: Mapping[str, FieldSpec]) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": {name: dict(f.schema) for name, f in fields.items()},
        "required": list(fields),
        "additionalProperties": False,
    }


def object_schema(
    fields: Mapping[str, FieldSpec], *, title: str = "", description: str = "", closed: bool = True
) -> dict[str, Any]:
    """The top-level JSON Schema (draft 2020-12) of a message with exactly `fields`, all required.

    ``closed=False`` allows extra top-level keys (for topics a producer may extend, e.g. metrics).
    """
    s: dict[str, Any] = {"$schema": DIALECT, **_object(fields)}
    if not closed:
        s["additionalProperties"] = True
    if title:
        s["title"] = title
    if description:
        s["description"] = description
    return s


def describe_fields(schema: Mapping[str, Any]) -> list[str]:
    """Field names of an object schema with their shapes, e.g. ``['pose[6]', 'valid']``."""
    out = []
    for name, sub in (schema.get("properties") or {}).items():
        out.append(name + _shape(sub))
    return out


def _shape(sub: Mapping[str, Any]) -> str:
    if sub.get("type") == "array":
        n = sub.get("maxItems") if sub.get("maxItems") == sub.get("minItems") else None
        return f"[{n if n is not None else 'n'}]" + _shape(sub.get("items") or {})
    if sub.get("type") == "object" and "properties" in sub:
        return "{" + ",".join(sub["properties"]) + "}"
    if sub.get("type") == "object":
        return "{…}"
    return ""
