"""Signal names ``topic.field[.index]`` (``/plant/truth.body_pose.4``), checked against schemas.

The topic part may be a glob: ``/fw/leg*/control.f_target`` is one signal per matching topic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tools.errors import LogFileError
from tools.logtools.reader import ChannelInfo
from tools.logtools.schema import describe_fields
from tools.logtools.topicsel import compile_pattern


@dataclass(frozen=True)
class Signal:
    """A resolved signal: topic, dotted path inside the message, and its unit text (if any)."""

    text: str
    topic: str
    path: str
    description: str = ""


def expand_signals(texts: list[str], topics: Mapping[str, ChannelInfo]) -> list[str]:
    """Signals whose topic part is a glob (``/fw/leg*/control.f_target``), one per topic."""
    out: list[str] = []
    for text in texts:
        if not any(c in text for c in "*?["):
            out.append(text)
            continue
        found: list[str] = []
        for k in [i for i, c in enumerate(text) if c == "."]:
            pat = compile_pattern(text[:k])
            found = [f"{t}{text[k:]}" for t in topics if pat.search(t)]
            if found:
                break
        if not found:
            raise LogFileError(f"signal '{text}': no topic matches (topics: "
                               f"{', '.join(sorted(topics)) or 'none'})")
        out += found
    return out


def resolve_signal(text: str, topics: Mapping[str, ChannelInfo], source: str = "") -> Signal:
    """Split `text` into a known topic and a field path checked against the topic's schema.

    An unknown topic or field is one `LogFileError` line that lists what exists.
    """
    prefix = f"{source}: " if source else ""
    match = max((t for t in topics if text.startswith(t + ".")), key=len, default=None)
    if match is None:
        if text in topics:
            fields = ", ".join(describe_fields(topics[text].schema)) or "?"
            raise LogFileError(f"{prefix}signal '{text}' names a topic, add a field: {fields}")
        known = ", ".join(sorted(topics)) or "none"
        raise LogFileError(f"{prefix}signal '{text}': no such topic (topics: {known})")
    path = text[len(match) + 1 :]
    schema = topics[match].schema
    desc = _check_path(schema, path.split("."))
    if desc is None:
        fields = ", ".join(describe_fields(schema)) or "?"
        raise LogFileError(
            f"{prefix}signal '{text}': {match} has no field '{path}'; fields: {fields}"
        )
    return Signal(text, match, path, desc)


def _check_path(schema: Mapping[str, Any], parts: list[str]) -> str | None:
    """The description of the addressed sub-schema, "" if unknown but possible, None if invalid."""
    node: Mapping[str, Any] = schema
    desc = ""
    for part in parts:
        desc = str(node.get("description", desc)) if node is not schema else desc
        kind = node.get("type")
        if kind == "array":
            if not part.isdigit():
                return None
            n = node.get("maxItems")
            if n is not None and int(part) >= n:
                return None
            node = node.get("items") or {}
        elif kind == "object" or "properties" in node:
            props = node.get("properties") or {}
            if part in props:
                node = props[part]
            elif isinstance(node.get("additionalProperties"), Mapping):
                node = node["additionalProperties"]
            elif node.get("additionalProperties") is False or props:
                return None
            else:
                return ""
        else:
            return "" if not node else None
    return str(node.get("description", desc))
