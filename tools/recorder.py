"""The MCAP recorder: every frame, all firmware telemetry and the plant's truth, in sim time.

File layout (what `wheelleg log` relies on; see docs/logs.md):

- header, then the metadata record ``"run"`` (`tools.run_metadata`: scenario, seed, overrides,
  versions, git revision, clock source) and the attachments (DBC, parameter files), all before the
  first chunk, so a killed run still carries them;
- one JSON-encoded channel per topic (`tools.logtools.log_format`) with a JSON Schema (draft
  2020-12) named after the topic and its nondeterministic fields in the channel metadata;
- zstd chunks, closed at every multiple of ``flush_period_ns`` of *log* time (sim time) and the file
  object flushed then, so a killed run loses at most what came after (one flush period);
- the summary (schemas, channels, statistics, chunk/attachment/metadata indexes) on `close()`.

``log_time == publish_time ==`` sim time + ``sim_epoch_ns`` (the run's start on the calendar,
recorded in the run metadata as ``sim_epoch_ns``; see `tools.logtools.timebase`); callers pass sim
time. ``sequence`` counts each channel's messages from 0. log_time must not decrease within a
channel (the recorder refuses it: the tools rely on it). Messages are appended by
`tools.fast_mcap_writer.FastWriter` (the library's writer with a cheaper message append): a
message's record is checked, numbered and encoded at once and appended with the ones after it in
one batch before anything else reaches the writer (frame records, a channel, a flush, the close),
so the file's bytes are those of appending each at once.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.errors import WheellegError
from tools.errors import LogFileError
from tools.fast_mcap_writer import FastWriter
from tools.frame_records import CAN_FRAME_SCHEMA, FrameChannels, FrameEncoder
from tools.logtools.log_format import (
    NONDETERMINISTIC_KEY,
    RUN_METADATA,
    encode_message,
    schema_name,
)
from tools.logtools.schema import DIALECT
from tools.logtools.timebase import EPOCH_KEY
from tools.run_metadata import package_version

__all__ = ["CAN_FRAME_SCHEMA", "ChannelMeta", "Recorder", "RecorderError"]

_PENDING_MAX = 64  # records held at most: a lockstep tick holds ~15, the real-time log drains 64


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


class Recorder(FrameChannels):
    """Write one run to an MCAP file (see the module docstring for the layout).

    Also satisfies the firmware's `Telemetry` protocol (`declare`, `publish`), so the firmware's
    telemetry can be handed the recorder directly. The CAN frame channels: `FrameChannels`.
    """

    error = RecorderError

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: Mapping[str, str],
        attachments: Sequence[tuple[str, bytes, str]] = (),
        flush_period_ns: int = 1_000_000_000,
        chunk_size: int = 1 << 20,
        sim_epoch_ns: int = 0,
        background_compression: bool = True,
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
        self._writer: FastWriter | None = FastWriter(self._fh, chunk_size=chunk_size,
                                                     background=background_compression)
        self._writer.start(profile="", library=f"wheelleg/{package_version('wheelleg')}")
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
        self._frame_encoder = FrameEncoder()  # the compiled path of `frame_batches`
        # records numbered but not yet appended: (channel id, log time, data, sequence)
        self._pending: list[tuple[int, int, bytes, int]] = []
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
        if cid != len(self._topic_of):
            raise RecorderError(f"topic {topic}: unexpected channel id {cid}")  # library changed
        self._add_channel(cid, ChannelMeta(topic, "json", schema_name(topic), "jsonschema", data))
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
        self._add_channel(
            cid, ChannelMeta(topic, message_encoding, schema_name, schema_encoding,
                             bytes(schema_data))
        )
        return cid

    def _add_channel(self, cid: int, meta: ChannelMeta) -> None:
        self.channel_meta.append(meta)
        self._topic_of.append(meta.topic)
        self._last.append(-1)
        self._seq.append(0)
        self._by_topic[meta.topic] = cid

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

    def write_encoded(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Write an already JSON-encoded message (`encode_message`), e.g. the real-time log's."""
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
        pending = self._pending
        pending.append((cid, t_ns + self.sim_epoch_ns, data, seq))
        if len(pending) >= _PENDING_MAX:
            self._open_writer()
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
    def _hold(self, records: list[tuple[int, int, bytes, int]]) -> None:
        """Records numbered in order, appended with the pending ones (`_open_writer`)."""
        self._pending.extend(records)
        if len(self._pending) >= _PENDING_MAX:
            self._open_writer()

    def _live_writer(self) -> FastWriter:
        """The writer, unless the recorder is closed (the pending records not appended: for
        the frame encoder, which writes them with the frames)."""
        if self._writer is None:
            raise RecorderError(f"{self.path}: the recorder is closed")
        return self._writer

    def _open_writer(self) -> FastWriter:
        """The writer, with the pending records appended (everything that reaches the writer
        goes through here or the frame encoder first: the records stay in the order they were
        numbered)."""
        w = self._live_writer()
        if self._pending:
            w.append_many(self._pending)
            self._pending.clear()
        return w

    def close(self) -> None:
        """Write the last chunk, the summary and the footer. Safe to call twice."""
        if self._writer is None:
            return
        w = self._open_writer()
        self._writer = None
        self._last = []
        try:
            w.finish()
        finally:
            self._fh.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
