"""How a message goes into a wheelleg log, for the recorder and every reader alike.

A message is compact JSON (orjson; numpy arrays allowed, NaN/inf written as ``null``) on a channel
whose JSON Schema is named after its topic; the channel metadata ``wheelleg.nondeterministic`` lists
the top-level fields whose values depend on wall time (``*`` = the whole topic), which
`wheelleg log compare` ignores; the run's facts are the metadata record ``run``. See docs/logs.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import orjson

NONDETERMINISTIC_KEY = "wheelleg.nondeterministic"
RUN_METADATA = "run"

_OPTS = orjson.OPT_SERIALIZE_NUMPY


def _default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy values orjson does not take natively (e.g. 0-d, bool_)
        return o.tolist()
    if isinstance(o, bytes | bytearray | memoryview):
        return bytes(o).hex()
    raise TypeError(f"cannot log a value of type {type(o).__name__}")


def encode_message(msg: Mapping[str, Any]) -> bytes:
    """Compact JSON of `msg` (orjson, numpy arrays in C); NaN/inf become ``null``."""
    return orjson.dumps(msg, default=_default, option=_OPTS)


def schema_name(topic: str) -> str:
    """``/fw/leg0/estimate`` -> ``wheelleg.fw.leg0.estimate``."""
    return "wheelleg." + topic.strip("/").replace("/", ".")
