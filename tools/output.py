"""Shared output conventions of the CLI: `--json` prints one JSON object as the last line."""

from __future__ import annotations

import json
import math
from typing import Any


def _clean(value: Any) -> Any:
    """Make a value JSON-safe: numpy scalars/arrays to Python, NaN/inf to None."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(obj: dict[str, Any]) -> None:
    """Print `obj` as one JSON line (the last line of a `--json` run)."""
    print(json.dumps(_clean(obj), sort_keys=False), flush=True)


def to_jsonable(obj: Any) -> Any:
    return _clean(obj)
