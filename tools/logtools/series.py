"""Time series of a log's topics as numpy arrays: what metrics, `plot` and `report` compute on.

`load_series(path, topics)` decodes only the requested topics. A field is addressed by its name
or a dotted path into nested objects/arrays (``legs.2.plate_pose``); ``*`` takes every element
(``legs.*.plate_pose`` is N messages x legs x 6); vector fields
come back stacked (N messages x 6), ``null`` (NaN in the producer) as NaN.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tools.errors import LogFileError
from tools.logtools.log_format import encode_message
from tools.logtools.reader import open_log
from tools.logtools.schema import describe_fields


class LogSeries:
    """Messages per topic with their log times; arrays built on demand and cached."""

    def __init__(
        self,
        records: Mapping[str, tuple[Sequence[int], Sequence[Mapping[str, Any]]]],
        schemas: Mapping[str, Mapping[str, Any]] | None = None,
        source: str = "<memory>",
    ) -> None:
        self._times = {t: np.asarray(ts, dtype=np.int64) for t, (ts, _) in records.items()}
        self._msgs = {t: list(ms) for t, (_, ms) in records.items()}
        self._schemas = dict(schemas or {})
        self._cache: dict[tuple[str, str], np.ndarray] = {}
        self.source = source

    @classmethod
    def from_messages(
        cls,
        items: Iterable[tuple[str, int, Mapping[str, Any]]],
        topics: Iterable[str] | None = None,
    ) -> LogSeries:
        """Build from (topic, t_ns, msg) triples held in memory (the same shape a log holds).

        Messages are copied through JSON, so numpy values and NaN look exactly as they would
        after a round trip through a log.
        """

        want = None if topics is None else set(topics)
        recs: dict[str, tuple[list[int], list[dict]]] = {}
        for topic, t, msg in items:
            if want is not None and topic not in want:
                continue
            ts, ms = recs.setdefault(topic, ([], []))
            ts.append(int(t))
            ms.append(json.loads(encode_message(msg)))
        return cls(recs)

    # -- access -----------------------------------------------------------------------------
    @property
    def topics(self) -> list[str]:
        return list(self._msgs)

    def has(self, topic: str) -> bool:
        return topic in self._msgs

    def count(self, topic: str) -> int:
        return len(self._msgs[self._topic(topic)])

    def messages(self, topic: str) -> list[Mapping[str, Any]]:
        """The decoded messages of `topic`, in order (do not modify)."""
        return self._msgs[self._topic(topic)]

    def t_ns(self, topic: str) -> np.ndarray:
        """Log times of `topic`'s messages, int64 ns."""
        return self._times[self._topic(topic)]

    def t_s(self, topic: str, origin_ns: int = 0) -> np.ndarray:
        """Log times in seconds from `origin_ns` (for plotting; computed from integer ns)."""
        return (self.t_ns(topic) - origin_ns) * 1e-9

    def field(self, topic: str, path: str) -> np.ndarray:
        """Values of field `path` of every message of `topic`.

        Numbers -> float64 (null -> NaN); booleans -> bool; integers -> int64 unless a null
        forces float; strings -> a str array; vectors -> (N, ...) stacked.
        """
        key = (self._topic(topic), path)
        if key not in self._cache:
            self._cache[key] = self._build(*key)
        return self._cache[key]

    def fields(self, topic: str) -> list[str]:
        """Field names (with shapes) from the schema, or from the first message."""
        schema = self._schemas.get(topic)
        if schema and schema.get("properties"):
            return describe_fields(schema)
        msgs = self._msgs.get(topic) or [{}]
        return list(msgs[0])

    # -- internals --------------------------------------------------------------------------
    def _topic(self, topic: str) -> str:
        if topic not in self._msgs:
            known = ", ".join(sorted(self._msgs)) or "none"
            raise LogFileError(f"{self.source}: topic '{topic}' not loaded (loaded: {known})")
        return topic

    def _build(self, topic: str, path: str) -> np.ndarray:
        parts = path.split(".")
        values = []
        for i, msg in enumerate(self._msgs[topic]):
            try:
                values.append(_resolve(msg, parts))
            except (KeyError, IndexError, ValueError, TypeError):
                raise self._missing(topic, path, i) from None
        if not values:
            return np.empty(0)
        if all(isinstance(v, str) for v in values):
            return np.asarray(values, dtype=str)
        if all(isinstance(v, bool) for v in values):
            return np.asarray(values, dtype=bool)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            return np.asarray(values, dtype=np.int64)
        try:
            arr = np.asarray(values, dtype=float)  # None -> NaN, nested lists stack
        except (TypeError, ValueError) as e:
            raise LogFileError(f"{self.source}: {topic}.{path} is not numeric/ragged: {e}") from e
        return arr

    def _missing(self, topic: str, path: str, index: int) -> LogFileError:
        fields = ", ".join(self.fields(topic))
        return LogFileError(
            f"{self.source}: no field '{path}' in {topic} (message {index}); fields: {fields}"
        )


def _resolve(v: Any, parts: Sequence[str]) -> Any:
    """Follow a dotted path; ``*`` maps the rest of the path over every element of a list."""
    for k, p in enumerate(parts):
        if p == "*":
            if not isinstance(v, list):
                raise TypeError("'*' needs an array")
            return [_resolve(x, parts[k + 1 :]) for x in v]
        v = v[int(p)] if isinstance(v, list) else v[p]
    return v


def load_series(path: str | Path, topics: Iterable[str]) -> LogSeries:
    """Decode only `topics` of the log at `path` (an unknown topic is one clear error).

    Times are sim time (log_time minus the run's ``sim_epoch_ns``), as the metrics saw them.
    """
    wanted = list(dict.fromkeys(topics))
    with open_log(path) as log:
        by_topic = log.topics()
        log.resolve_topics(wanted)
        epoch = log.sim_epoch_ns()
        recs: dict[str, tuple[list[int], list[dict]]] = {t: ([], []) for t in wanted}
        for ch, t, msg in log.decoded(wanted):
            ts, ms = recs[ch.topic]
            ts.append(t - epoch)
            ms.append(msg)
        schemas = {t: by_topic[t].schema for t in wanted}
    return LogSeries(recs, schemas, source=str(path))
