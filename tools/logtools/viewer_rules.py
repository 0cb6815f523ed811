"""Does a channel's JSON Schema load in Foxglove, Lichtblick and PlotJuggler? The rules, checked.

The rules are those of the viewers' JSON-Schema parser (Lichtblick's
``packages/mcap-support/src/parseJsonSchema.ts``, the same code as Foxglove Studio's), which
turns a schema into message datatypes or throws — and a channel whose schema throws cannot be
plotted at all. Written here because no Python package carries them:

- the root and every nested object have ``"type": "object"`` and declared ``properties``
  (an object without them — a map via ``additionalProperties`` — is rejected);
- every property has one ``type`` (a string, not a list such as ``["number", "null"]``) out of
  boolean, string, number, integer, object, array; ``anyOf``/``allOf``/``not``/``$ref`` are
  not read (a nullable ``anyOf`` leaves the type undefined); ``oneOf`` only as a list of
  number ``const`` values (an enum with titles);
- a string may carry ``contentEncoding`` only as ``base64``;
- an array has one ``items`` schema whose type is boolean, string (no contentEncoding), number,
  integer or object — no nested arrays, no tuple ``items`` lists;
- extra keys (``additionalProperties`` other than false) are refused even next to
  ``properties``: the viewer would not see them.

`layout_problems` checks a layout (Foxglove's layout JSON, as Lichtblick imports it) against
what the viewer reads of it; a key it does not read is silently ignored, so nothing else shows:

- a plot path's ``.@modifier`` must be one the time plot applies (``panels/Plot/constants.ts``
  ``MATH_FUNCTIONS``, and ``derivative``); any other, e.g. ``.@degrees``, plots the raw value;
- a 3D panel's ``transforms`` holds per-frame settings only (``frame:<id>`` keys); the display
  settings (labels, axes, preloading) live in ``scene.transforms``
  (``panels/ThreeDeeRender/IRenderer.ts`` ``RendererConfig``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SCALARS = ("boolean", "string", "number", "integer")
PLOT_MODIFIERS = frozenset((
    "abs", "acos", "asin", "atan", "ceil", "cos", "log", "log1p", "log2", "log10", "round",
    "sign", "sin", "sqrt", "tan", "trunc", "derivative",
))
SCENE_TRANSFORM_KEYS = frozenset((
    "editable", "showLabel", "labelSize", "axisScale", "lineWidth", "lineColor",
    "enablePreloading", "maxPreloadMessages",
))
_UNREAD = ("anyOf", "allOf", "not", "$ref", "if", "patternProperties")


def viewer_problems(schema: Mapping[str, Any]) -> list[str]:
    """Every rule `schema` breaks, one line each naming the field path; [] = the viewers load it."""
    out: list[str] = []
    _object(schema, "<root>", out)
    return out


def _object(s: Mapping[str, Any], path: str, out: list[str]) -> None:
    if not isinstance(s, Mapping) or s.get("type") != "object":
        t = s.get("type") if isinstance(s, Mapping) else type(s).__name__
        out.append(f"{path}: expected \"type\": \"object\", got {t!r}")
        return
    props = s.get("properties")
    if not isinstance(props, Mapping):
        out.append(f"{path}: an object must declare its properties (a map cannot be parsed)")
        props = {}
    extra = s.get("additionalProperties")
    if extra is not None and extra is not False:
        out.append(f"{path}: additionalProperties (a map): keys the viewer cannot see")
    for name, sub in props.items():
        _field(sub, f"{path}.{name}" if path != "<root>" else name, out)


def _field(s: Any, path: str, out: list[str]) -> None:
    if not isinstance(s, Mapping):
        out.append(f"{path}: schema is not an object")
        return
    for key in _UNREAD:
        if key in s:
            out.append(f"{path}: '{key}' is not read by the viewer (type left undefined)")
    if "oneOf" in s:
        alts = s["oneOf"]
        if not (isinstance(alts, list) and all(
            isinstance(a, Mapping) and isinstance(a.get("const"), int | float) for a in alts
        )):
            out.append(f"{path}: oneOf alternatives must all be number consts")
        return
    t = s.get("type")
    if not isinstance(t, str):
        out.append(f"{path}: needs one type string, got {t!r}")
        return
    if t == "object":
        _object(s, path, out)
    elif t == "array":
        _items(s.get("items"), path, out)
    elif t == "string":
        enc = s.get("contentEncoding")
        if enc is not None and enc != "base64":
            out.append(f"{path}: contentEncoding {enc!r} (only base64 is read)")
    elif t not in SCALARS:
        out.append(f"{path}: unsupported type {t!r}")


def _items(item: Any, path: str, out: list[str]) -> None:
    if not isinstance(item, Mapping):
        out.append(f"{path}: an array needs one 'items' schema (got {type(item).__name__})")
        return
    t = item.get("type")
    if t == "object":
        _object(item, path + "[]", out)
    elif t == "string" and item.get("contentEncoding") is not None:
        out.append(f"{path}[]: array item strings cannot carry contentEncoding")
    elif t == "array":
        out.append(f"{path}: nested array (array of arrays) is not supported")
    elif not isinstance(t, str) or t not in SCALARS:
        out.append(f"{path}[]: unsupported array item type {t!r}")
    for key in _UNREAD:
        if key in item:
            out.append(f"{path}[]: '{key}' is not read by the viewer")


def layout_problems(doc: Mapping[str, Any]) -> list[str]:
    """Every layout setting the viewer would ignore, one line each naming the panel and key."""
    out: list[str] = []
    for panel, cfg in doc.get("configById", {}).items():
        for series in cfg.get("paths", []):
            path = series.get("value", "")
            if ".@" in path and (mod := path.rsplit(".@", 1)[1]) not in PLOT_MODIFIERS:
                out.append(f"{panel}: {path}: the plot does not apply '@{mod}' (raw values)")
        if panel.startswith("3D!"):
            for key in cfg.get("transforms", {}):
                if not key.startswith("frame:"):
                    out.append(f"{panel}.transforms.{key}: not a 'frame:<id>' key (display "
                               "settings go in scene.transforms)")
            for key in cfg.get("scene", {}).get("transforms", {}):
                if key not in SCENE_TRANSFORM_KEYS:
                    out.append(f"{panel}.scene.transforms.{key}: not a transforms setting")
    return out
