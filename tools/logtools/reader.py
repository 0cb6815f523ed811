"""The one way the log tools open a complete MCAP file: summary, channels, fast message iteration.

Every failure to read a file becomes one `LogFileError` line naming the file and what is wrong
(missing, empty, not MCAP, truncated, corrupt). The mcap library reads the header, the summary, the
metadata and the attachments; messages are pulled out of each (zstd) chunk by
`tools.logtools.mcap_records`, and only for the requested channels — that keeps `plot`/`report` of
a long run at seconds rather than minutes. A file without a footer (a killed run) is refused here;
`tools.logtools.scanner` walks it.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Header, Schema, Statistics
from mcap.summary import Summary

from tools.errors import LogFileError, UsageError
from tools.logtools.log_format import NONDETERMINISTIC_KEY, RUN_METADATA
from tools.logtools.mcap_records import (
    FOOTER_LEN,
    MAGIC,
    READ_ERRORS,
    RECORD_HEAD,
    check_file,
    chunk_payload,
    iter_chunk_messages,
    iter_records,
    opname,
    parse_chunk,
    truncated_message,
)
from tools.logtools.scanner import Scanner
from tools.logtools.timebase import EPOCH_KEY
from tools.logtools.topicsel import select

__all__ = ["ChannelInfo", "LogReader", "check_file", "decode_message", "open_log"]


@dataclass(frozen=True)
class ChannelInfo:
    """A channel as the tools see it: topic, JSON Schema (parsed) and nondeterministic fields."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: dict[str, Any]
    nondeterministic: frozenset[str] = field(default_factory=frozenset)
    schema_data: bytes = b""  # the raw schema of a non-JSON channel (protobuf descriptor set)

    @property
    def wholly_nondeterministic(self) -> bool:
        return "*" in self.nondeterministic


def channel_info(channel: Channel, schema: Schema | None) -> ChannelInfo:
    text = channel.metadata.get(NONDETERMINISTIC_KEY, "")
    parsed: dict[str, Any] = {}
    if schema is not None and schema.encoding == "jsonschema" and schema.data:
        try:
            parsed = json.loads(schema.data)
        except ValueError:
            parsed = {}
    return ChannelInfo(
        id=channel.id,
        topic=channel.topic,
        encoding=channel.message_encoding,
        schema_name=schema.name if schema is not None else "",
        schema=parsed,
        nondeterministic=frozenset(f for f in text.split(",") if f),
        schema_data=schema.data if schema is not None and not parsed else b"",
    )


def decode_message(ch: ChannelInfo, data: bytes) -> dict[str, Any]:
    """A message as a dict: JSON as is, protobuf (Foxglove's schemas) through its descriptor.

    Raises ValueError on a message that does not decode.
    """
    if ch.encoding == "protobuf":
        from google.protobuf.message import DecodeError

        from tools.logtools.protobuf import decoder

        try:
            return decoder(ch.schema_name, ch.schema_data)(data)
        except DecodeError as e:
            raise ValueError(str(e)) from e
    return json.loads(data)


class LogReader:
    """An open, complete MCAP log (has a footer). Use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path, self.size = check_file(path)
        self._fh = self.path.open("rb")
        try:
            self._check_footer()
            self._fh.seek(0)
            self._mcap = SeekingReader(self._fh)
            self.header: Header = self._mcap.get_header()
            self.summary: Summary | None = self._mcap.get_summary()
            if self.summary is not None:
                self.channels = {
                    cid: channel_info(ch, self.summary.schemas.get(ch.schema_id))
                    for cid, ch in self.summary.channels.items()
                }
            else:
                self.channels = self._channels_by_scan()
        except LogFileError:
            self._fh.close()
            raise
        except (*READ_ERRORS, EOFError) as e:
            self._fh.close()
            raise LogFileError(f"{self.path}: corrupt MCAP log: {e}") from e

    def _check_footer(self) -> None:
        if self.size < 2 * len(MAGIC) + FOOTER_LEN:
            raise LogFileError(truncated_message(self.path))
        self._fh.seek(self.size - len(MAGIC) - FOOTER_LEN)
        tail = self._fh.read()
        if tail[-len(MAGIC):] != MAGIC or tail[0] != Opcode.FOOTER:
            raise LogFileError(truncated_message(self.path))

    def _channels_by_scan(self) -> dict[int, ChannelInfo]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for body in self._chunk_bodies():
            buf = chunk_payload(parse_chunk(body))
            for op, start, length in iter_records(buf):
                rec = ReadDataStream(io.BytesIO(buf[start : start + length]))
                if op == Opcode.SCHEMA:
                    s = Schema.read(rec)
                    schemas[s.id] = s
                elif op == Opcode.CHANNEL:
                    c = Channel.read(rec)
                    channels[c.id] = c
        return {cid: channel_info(c, schemas.get(c.schema_id)) for cid, c in channels.items()}

    def _chunk_bodies(
        self, wanted: set[int] | None = None, start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[bytes]:
        """The chunks that may hold messages of `wanted` in [start_ns, end_ns), in file order:
        by the chunk indexes when the summary has them, else by a scan."""
        if self.summary is None:
            for _, op, body in Scanner(self.path, keep=(Opcode.CHUNK,)):
                if op == Opcode.CHUNK:
                    yield body
            return
        for ci in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if start_ns is not None and ci.message_end_time < start_ns:
                continue
            if end_ns is not None and ci.message_start_time >= end_ns:
                continue
            if wanted is not None and ci.message_index_offsets and not (
                wanted & ci.message_index_offsets.keys()
            ):
                continue
            yield self._chunk_at(ci.chunk_start_offset)

    def _chunk_at(self, offset: int) -> bytes:
        self._fh.seek(offset)
        op, length = RECORD_HEAD.unpack(self._fh.read(RECORD_HEAD.size))
        if op != Opcode.CHUNK:
            raise LogFileError(f"{self.path}: chunk index points at a {opname(op)} record")
        return self._fh.read(length)

    # -- what the summary knows -------------------------------------------------------------
    @property
    def statistics(self) -> Statistics | None:
        return self.summary.statistics if self.summary is not None else None

    def time_range(self) -> tuple[int, int]:
        """(first, last) log_time in ns (0, 0 for a log without messages)."""
        st = self.statistics
        if st is not None:
            return (st.message_start_time, st.message_end_time) if st.message_count else (0, 0)
        times = [t for _, t, _, _ in self.messages()]
        return (min(times), max(times)) if times else (0, 0)

    def topics(self) -> dict[str, ChannelInfo]:
        return {c.topic: c for c in self.channels.values()}

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (``run`` holds scenario, seed, versions, ...)."""
        try:
            return {m.name: dict(m.metadata) for m in self._mcap.iter_metadata()}
        except (*READ_ERRORS, EOFError) as e:
            raise LogFileError(f"{self.path}: corrupt metadata: {e}") from e

    def run_metadata(self) -> dict[str, str]:
        return self.metadata().get(RUN_METADATA, {})

    def sim_epoch_ns(self) -> int:
        """log_time of sim time 0 (the run's start on the calendar; 0 in older logs)."""
        text = self.run_metadata().get(EPOCH_KEY, "0")
        if not text.isdigit():
            raise LogFileError(f"{self.path}: run metadata {EPOCH_KEY}={text!r} is not ns")
        return int(text)

    def attachments(self) -> list[Any]:
        """The Attachment records (name, media_type, data, log_time, create_time)."""
        try:
            return list(self._mcap.iter_attachments())
        except (*READ_ERRORS, EOFError) as e:
            raise LogFileError(f"{self.path}: corrupt attachment: {e}") from e

    # -- messages ---------------------------------------------------------------------------
    def resolve_topics(self, topics: Iterable[str] | None) -> set[int] | None:
        """Channel ids of `topics`: names, globs or ``re:`` patterns (`tools.logtools.topicsel`);
        None = all; a pattern matching nothing is an error naming the known topics."""
        if topics is None:
            return None
        by_topic = self.topics()
        try:
            chosen = select(by_topic, list(topics))
        except UsageError as e:
            raise LogFileError(f"{self.path}: {e}") from None
        return {by_topic[t].id for t in chosen}

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        """(channel, log_time, sequence, raw JSON) in file order; `end_ns` is exclusive."""
        wanted = self.resolve_topics(topics)
        try:
            for body in self._chunk_bodies(wanted, start_ns, end_ns):
                # a flipped bit in zstd data can inflate to the right size: the CRC tells
                buf = chunk_payload(parse_chunk(body), validate_crc=True)
                for cid, t, seq, data in iter_chunk_messages(buf, wanted):
                    if start_ns is not None and t < start_ns:
                        continue
                    if end_ns is not None and t >= end_ns:
                        continue
                    yield self.channels[cid], t, seq, data
        except KeyError as e:
            raise LogFileError(f"{self.path}: message on unknown channel {e}") from e
        except READ_ERRORS as e:
            raise LogFileError(f"{self.path}: corrupt chunk: {e}") from e

    def decoded(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[ChannelInfo, int, dict[str, Any]]]:
        """(channel, log_time, message dict) in file order."""
        for ch, t, _, data in self.messages(topics, start_ns, end_ns):
            try:
                yield ch, t, decode_message(ch, data)
            except ValueError as e:
                raise LogFileError(f"{self.path}: {ch.topic} at {t} ns is not JSON: {e}") from e

    # -- lifecycle --------------------------------------------------------------------------
    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_log(path: str | Path) -> LogReader:
    """Open a complete log or raise one `LogFileError` line."""
    return LogReader(path)
