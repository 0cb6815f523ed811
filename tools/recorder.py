"""The MCAP recorder: every frame, all firmware telemetry and the plant's truth, in sim time.

File layout (what `wheelleg log` relies on; see docs/logs.md):

- header, then the metadata record ``"run"`` (scenario, seed, overrides, versions, git revision,
  clock source) and the attachments (DBC, parameter files), all before the first chunk, so a
  killed run still carries them;
- one JSON-encoded channel per topic with a JSON Schema (draft 2020-12) named after the topic;
  channel metadata ``wheelleg.nondeterministic`` lists the fields whose values depend on wall time
  (``*`` = the whole topic), which `wheelleg log compare` ignores;
- zstd chunks, closed at every multiple of ``flush_period_ns`` of *log* time (sim time) and the file
  object flushed then, so a killed run loses at most the chunk in progress (one flush period);
- the summary (schemas, channels, statistics, chunk/attachment/metadata indexes) on `close()`.

``log_time == publish_time ==`` sim time + ``sim_epoch_ns`` (the run's start on the calendar,
recorded in the run metadata as ``sim_epoch_ns``; see `tools.logtools.timebase`); callers pass sim
time. ``sequence`` counts each channel's messages from 0. log_time must not decrease within a
channel (the recorder refuses it: the tools rely on it).

Cost: the mcap Writer spends ≈4 µs of Python per message, which at ≈70 messages per whole-robot
cycle would eat most of the cycle budget (DESIGN.md), so `_FastWriter` appends message records
to the library's own chunk builder in one ``struct.pack`` and leaves everything else (chunking,
compression, indexes, statistics, summary) to the library. It checks the library internals it
touches when constructed and falls back to ``Writer.add_message`` if they ever change; a test
keeps both paths byte-identical. Figures: ``wheelleg bench log``.
"""

from __future__ import annotations

import itertools
import json
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from hal.errors import WheellegError
from tools.errors import LogFileError
from tools.logtools.schema import (
    DIALECT,
    FieldSpec,
    integer,
    object_schema,
    string,
)
from tools.logtools.timebase import EPOCH_KEY

__all__ = [
    "CAN_FRAME_SCHEMA",
    "NONDETERMINISTIC_KEY",
    "FieldSpec",
    "Recorder",
    "RecorderError",
    "encode_message",
    "object_schema",
    "run_metadata",
    "schema_name",
]

NONDETERMINISTIC_KEY = "wheelleg.nondeterministic"
RUN_METADATA = "run"

CAN_FRAME_SCHEMA = object_schema(
    {
        "bus": string("bus name: leg0..leg3, body", pattern=r"^[A-Za-z0-9_]+$"),
        "id": integer("", "CAN identifier (> 0x7FF means extended)", minimum=0),
        "dlc": integer("bytes", "payload length", minimum=0),
        "data": string("payload, lower-case hex", pattern=r"^([0-9a-f]{2})*$"),
        "dir": string("tx = sent by the firmware, rx = received by it", enum=("tx", "rx")),
        "t_ns": integer("ns", "bus timestamp (sim time) = log_time"),
    },
    title="CAN frame",
)

_BUS_NAME = re.compile(r"^[A-Za-z0-9_]+$")
_FRAME = b'%s%d,"dlc":%d,"data":"%s","dir":"%s","t_ns":%d}'  # after {"bus":"<bus>","id":
_DIRECTIONS = {"tx": b"tx", "rx": b"rx"}
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MSG_FIXED = 22  # channel(2) + sequence(4) + log_time(8) + publish_time(8)


@dataclass(frozen=True)
class ChannelMeta:
    """What a consumer of the written bytes needs to know of a channel."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


class RecorderError(WheellegError, ValueError):
    """A recorder call was given something a log cannot hold (bad topic, time going back, ...)."""


# --- JSON encoding ---------------------------------------------------------------------------


def _default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy values orjson does not take natively (e.g. 0-d, bool_)
        return o.tolist()
    if isinstance(o, bytes | bytearray | memoryview):
        return bytes(o).hex()
    raise TypeError(f"cannot log a value of type {type(o).__name__}")


_OPTS = orjson.OPT_SERIALIZE_NUMPY


def encode_message(msg: Mapping[str, Any]) -> bytes:
    """Compact JSON of `msg` (orjson, numpy arrays in C); NaN/inf become ``null``."""
    return orjson.dumps(msg, default=_default, option=_OPTS)


def schema_name(topic: str) -> str:
    """``/fw/leg0/estimate`` -> ``wheelleg.fw.leg0.estimate``."""
    return "wheelleg." + topic.strip("/").replace("/", ".")


# --- the writer ------------------------------------------------------------------------------


class _FastMessageIndex(MessageIndex):
    """`MessageIndex` whose `write` packs all entries in one call (the library packs each field
    of each entry separately: ~1 µs per message at every chunk close); same bytes."""

    def write(self, stream: Any) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        n = len(self.records)
        stream.write(struct.pack(f"<HI{2 * n}Q", self.channel_id, 16 * n,
                                 *itertools.chain.from_iterable(self.records)))
        stream.finish_record()


class _FastWriter(Writer):
    """`mcap.writer.Writer` with a cheaper message append (see the module docstring)."""

    def __init__(self, stream: Any, *, chunk_size: int) -> None:
        super().__init__(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._limit = chunk_size
        cb = getattr(self, "_Writer__chunk_builder", None)
        stats = getattr(self, "_Writer__statistics", None)
        self.fast = (
            cb is not None
            and stats is not None
            and all(hasattr(cb, a) for a in ("record_writer", "message_indices", "num_messages"))
            and callable(getattr(self, "_Writer__maybe_finalize_chunk", None))
        )
        self._cb, self._stats = cb, stats

    def append(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """Add one message record (log_time = publish_time); same bytes as `add_message`."""
        if not self.fast:
            self.add_message(channel_id, log_time, data, log_time, sequence)
            return
        st, cb = self._stats, self._cb
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _FastMessageIndex(channel_id, [])
        rw = cb.record_writer
        index.records.append((log_time, rw.count))
        cb.num_messages += 1
        rw.write(
            _MSG_HEAD.pack(
                Opcode.MESSAGE, _MSG_FIXED + len(data), channel_id, sequence, log_time, log_time
            )
            + data
        )
        if rw.count > self._limit:
            self._Writer__maybe_finalize_chunk()


# --- the recorder ----------------------------------------------------------------------------


class Recorder:
    """Write one run to an MCAP file (see the module docstring for the layout).

    Also satisfies the firmware's `Telemetry` protocol (`declare`, `publish`), so the firmware's
    telemetry can be handed the recorder directly.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: Mapping[str, str],
        attachments: Sequence[tuple[str, bytes, str]] = (),
        flush_period_ns: int = 1_000_000_000,
        chunk_size: int = 1 << 20,
        sim_epoch_ns: int = 0,
    ) -> None:
        bad = [k for k, v in metadata.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise RecorderError(f"metadata '{bad[0]}': keys and values must be strings (JSON text)")
        for item in attachments:
            if (
                len(item) != 3
                or not isinstance(item[0], str)
                or not isinstance(item[1], bytes | bytearray)
                or not isinstance(item[2], str)
            ):
                raise RecorderError(f"attachment {item!r:.60}: expected (name, bytes, media_type)")
        if not isinstance(flush_period_ns, int) or flush_period_ns <= 0:
            raise RecorderError(f"flush_period_ns must be a positive int (got {flush_period_ns!r})")
        if not isinstance(sim_epoch_ns, int) or sim_epoch_ns < 0:
            raise RecorderError(f"sim_epoch_ns must be an int >= 0 (got {sim_epoch_ns!r})")
        if sim_epoch_ns:
            metadata = {**metadata, EPOCH_KEY: str(sim_epoch_ns)}
        self.sim_epoch_ns = sim_epoch_ns
        self.path = Path(path)
        try:
            self._fh = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as e:
            raise LogFileError(f"{self.path}: cannot create log: {e.strerror}") from e
        self._writer: _FastWriter | None = _FastWriter(self._fh, chunk_size=chunk_size)
        self._writer.start(profile="", library=f"wheelleg/{_version('wheelleg')}")
        self._writer.add_metadata(RUN_METADATA, dict(metadata))
        for name, data, media_type in attachments:
            self._writer.add_attachment(0, 0, name, media_type, bytes(data))
        self._fh.flush()
        self._period = flush_period_ns
        self._next_flush = 0
        self.flushes = 0
        self.messages = 0
        # per channel id (index 0 unused): topic, last log_time, next sequence number
        self._topic_of: list[str] = [""]
        self._last: list[int] = [0]
        self._seq: list[int] = [0]
        self._by_topic: dict[str, int] = {}
        self._schema_of: dict[str, tuple[dict, tuple[str, ...]]] = {}
        self._observers: dict[str, list[Any]] = {}
        self._taps: list[Any] = []
        self._frame_head: dict[str, tuple[int, bytes]] = {}  # bus -> channel id, JSON prefix
        self.channel_meta: list[ChannelMeta | None] = [None]  # by channel id

    # -- channels ---------------------------------------------------------------------------
    def channel(
        self, topic: str, schema: Mapping[str, Any], *, nondeterministic_fields: Sequence[str] = ()
    ) -> int:
        """Register a JSON channel on `topic` with its JSON Schema; returns the channel id.

        `nondeterministic_fields`: top-level fields whose values depend on wall time (solve times,
        execution times), or ``("*",)`` for the whole topic; `compare` ignores them.
        """
        w = self._open_writer()
        if not isinstance(topic, str) or not topic.startswith("/") or topic in self._by_topic:
            why = "is already registered" if topic in self._by_topic else "must start with '/'"
            raise RecorderError(f"topic {topic!r} {why}")
        if not isinstance(schema, Mapping) or schema.get("type") != "object":
            raise RecorderError(f"topic {topic}: schema must be a JSON Schema of an object")
        fields = tuple(nondeterministic_fields)
        props = schema.get("properties") or {}
        unknown = [f for f in fields if f != "*" and f not in props]
        if unknown:
            raise RecorderError(
                f"topic {topic}: nondeterministic field '{unknown[0]}' is not in its schema"
            )
        full = {"$schema": DIALECT, **schema}
        data = json.dumps(full).encode()
        sid = w.register_schema(schema_name(topic), "jsonschema", data)
        cid = w.register_channel(topic, "json", sid, {NONDETERMINISTIC_KEY: ",".join(fields)})
        self.channel_meta.append(ChannelMeta(topic, "json", schema_name(topic), "jsonschema", data))
        if cid != len(self._topic_of):
            raise RecorderError(f"topic {topic}: unexpected channel id {cid}")  # library changed
        self._topic_of.append(topic)
        self._last.append(-1)
        self._seq.append(0)
        self._by_topic[topic] = cid
        self._schema_of[topic] = (dict(schema), fields)
        return cid

    def binary_channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
        message_encoding: str,
    ) -> int:
        """Register a channel of another encoding (e.g. protobuf with the schema as Foxglove's SDK
        gives it for its well-known types); messages go in through `write_encoded`."""
        w = self._open_writer()
        if not isinstance(topic, str) or not topic.startswith("/") or topic in self._by_topic:
            raise RecorderError(f"topic {topic!r} is already registered or lacks '/'")
        sid = w.register_schema(schema_name, schema_encoding, bytes(schema_data))
        cid = w.register_channel(topic, message_encoding, sid, {})
        self.channel_meta.append(
            ChannelMeta(topic, message_encoding, schema_name, schema_encoding, bytes(schema_data))
        )
        self._topic_of.append(topic)
        self._last.append(-1)
        self._seq.append(0)
        self._by_topic[topic] = cid
        return cid

    def add_tap(self, callback: Any) -> None:
        """Call `callback(channel_id, log_time_ns, data)` with every message written (encoded
        bytes, log time with the epoch); `channel_meta[channel_id]` describes the channel."""
        self._taps.append(callback)

    def observe(self, topic: str, callback: Any) -> None:
        """Call `callback(t_ns, msg)` on every message published on `topic` (before it is kept
        by nobody: the callback must not keep `msg`). Used by the derived views (3D scene)."""
        self._observers.setdefault(topic, []).append(callback)

    def declare(
        self, topic: str, schema: Mapping[str, Any], nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        """`Telemetry.declare`: `channel()`, idempotent for an identical redeclaration."""
        if self._schema_of.get(topic) == (dict(schema), tuple(nondeterministic_fields)):
            return
        self.channel(topic, schema, nondeterministic_fields=nondeterministic_fields)

    def channel_id(self, topic: str) -> int:
        """The id of a registered topic."""
        try:
            return self._by_topic[topic]
        except KeyError:
            raise RecorderError(f"topic {topic!r} was not registered") from None

    # -- messages ---------------------------------------------------------------------------
    def write(self, channel_id: int, log_time_ns: int, msg: Mapping[str, Any]) -> None:
        """Write `msg` (a dict; numpy values allowed) on `channel_id` at sim time `log_time_ns`."""
        try:
            data = encode_message(msg)
        except (TypeError, ValueError) as e:
            topic = self._topic_of[channel_id] if 0 < channel_id < len(self._topic_of) else "?"
            raise RecorderError(f"topic {topic}: {e}") from e
        self._append(channel_id, log_time_ns, data)

    def publish(self, topic: str, t_ns: int, msg: Mapping[str, Any]) -> None:
        """`Telemetry.publish`: `write()` by topic name (the message is serialised at once)."""
        cid = self._by_topic.get(topic)
        if cid is None:
            raise RecorderError(f"topic {topic!r} published before it was declared")
        self.write(cid, t_ns, msg)
        obs = self._observers.get(topic)
        if obs is not None:
            for cb in obs:
                cb(t_ns, msg)

    def frame(self, bus: str, t_ns: int, can_id: int, data: bytes, direction: str) -> None:
        """One CAN frame on topic ``/can/<bus>``; `direction` "tx" = sent by the firmware."""
        head = self._frame_head.get(bus)
        if head is None:
            if not isinstance(bus, str) or not _BUS_NAME.match(bus):
                raise RecorderError(f"bus name {bus!r}: letters, digits and '_' only")
            cid = self._by_topic.get("/can/" + bus) or self.channel("/can/" + bus, CAN_FRAME_SCHEMA)
            head = self._frame_head[bus] = (cid, f'{{"bus":"{bus}","id":'.encode())
        d = _DIRECTIONS.get(direction)
        if d is None:
            raise RecorderError(f"frame direction {direction!r}: expected 'tx' or 'rx'")
        if not 0 <= can_id <= 0x1FFFFFFF:
            raise RecorderError(f"CAN id {can_id:#x} out of range")
        self._append(head[0], t_ns, _FRAME % (head[1], can_id, len(data), data.hex().encode(), d,
                                              t_ns))

    def write_encoded(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Write an already JSON-encoded message (`encode_message`), e.g. one encoded in the
        real-time runner's cycle and written later in its slack."""
        self._append(channel_id, log_time_ns, data)

    def _append(self, cid: int, t_ns: int, data: bytes) -> None:
        if t_ns >= self._next_flush:
            self._cadence_flush(t_ns)
        try:
            last = self._last[cid]
        except (IndexError, TypeError):
            self._open_writer()  # a closed recorder says so
            raise RecorderError(f"unknown channel id {cid!r}") from None
        if t_ns < last or cid <= 0:
            if cid <= 0:
                raise RecorderError(f"unknown channel id {cid!r}")
            raise RecorderError(
                f"topic {self._topic_of[cid]}: log_time {t_ns} ns is before the previous {last} ns"
            )
        self._last[cid] = t_ns
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self.messages += 1
        self._writer.append(cid, t_ns + self.sim_epoch_ns, data, seq)  # type: ignore[union-attr]
        if self._taps:
            for tap in self._taps:
                tap(cid, t_ns + self.sim_epoch_ns, data)

    def _cadence_flush(self, t_ns: int) -> None:
        w = self._open_writer()
        if not isinstance(t_ns, int) or t_ns < 0:
            raise RecorderError(f"log_time must be a non-negative integer ns (got {t_ns!r})")
        w.flush()  # closes the chunk in progress (if it has messages), writes it, flushes the file
        self.flushes += 1
        self._next_flush = (t_ns // self._period + 1) * self._period

    def flush(self) -> None:
        """Close the chunk in progress and flush the file now (as at every cadence boundary)."""
        self._open_writer().flush()

    # -- lifecycle --------------------------------------------------------------------------
    def _open_writer(self) -> _FastWriter:
        if self._writer is None:
            raise RecorderError(f"{self.path}: the recorder is closed")
        return self._writer

    def close(self) -> None:
        """Write the last chunk, the summary and the footer. Safe to call twice."""
        if self._writer is None:
            return
        w, self._writer = self._writer, None
        self._last = []
        try:
            w.finish()
        finally:
            self._fh.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- run metadata ----------------------------------------------------------------------------

_PACKAGES = ("wheelleg", "numpy", "piqp", "python-can", "mcap", "zstandard", "pymunk", "cantools")


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def git_revision(repo: str | Path | None = None) -> str:
    """``git rev-parse HEAD`` (+ ``-dirty`` if the tree has changes), or ``unknown``."""
    import subprocess

    cwd = Path(repo) if repo is not None else Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=cwd, capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd, capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def run_metadata(
    scenario: str,
    seed: int,
    overrides: Sequence[str] = (),
    clock_source: str = "sim",
    extra: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """The ``run`` metadata record: every value is text (mcap metadata is str -> str)."""
    import platform

    versions = {"python": platform.python_version(), **{p: _version(p) for p in _PACKAGES}}
    out = {
        "scenario": scenario,
        "seed": str(int(seed)),
        "overrides": json.dumps(list(overrides)),
        "versions": json.dumps(versions),
        "git_revision": git_revision(),
        "clock_source": clock_source,
    }
    out.update(extra or {})
    return out
