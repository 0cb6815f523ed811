"""`--set KEY=VALUE` text written from values: the inverse of `hal.config.parse_override`.

Whatever writes an override for a run (a verb's dedicated flag, a sweep point) writes it here, so
the value parses back to exactly what was meant (floats round-trip, strings are TOML-escaped).
"""

from __future__ import annotations

import json
from typing import Any

from hal.errors import ConfigError


def toml_literal(v: Any) -> str:
    """A value as the TOML literal `--set` parses back to the same value (floats round-trip)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form; inf, -inf and nan are TOML literals too
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} as a --set value")


def assignment(key: str, value: Any) -> str:
    """``key=<literal>``, one `--set` argument."""
    return f"{key}={toml_literal(value)}"
