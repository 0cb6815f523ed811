"""The one way the log tools open an MCAP file: checks, summary, fast message iteration, scanning.

Every failure to read a file becomes one `LogFileError` line naming the file and what is wrong
(missing, empty, not MCAP, truncated, corrupt). The mcap library reads the header, the summary, the
metadata and the attachments; messages are pulled out of each (zstd) chunk with one
``struct.unpack_from`` per record instead of the library's per-field stream reads, and only for the
requested channels — that keeps `plot`/`report` of a long run at seconds rather than minutes.

`Scanner` walks the records of a file in order without trusting its end, and stops cleanly at the
first incomplete record: it is what `doctor` and `recover` use on a killed run.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Schema, Statistics
from mcap.summary import Summary

from tools.errors import LogFileError, UsageError
from tools.logtools.timebase import EPOCH_KEY
from tools.logtools.topicsel import select
from tools.recorder import NONDETERMINISTIC_KEY

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time
_MSG_FIXED = _MSG.size
_DECOMP = zstandard.ZstdDecompressor()

READ_ERRORS = (McapError, zstandard.ZstdError, struct.error, UnicodeDecodeError, ValueError)


def truncated_message(path: Path) -> str:
    return (
        f"{path}: truncated MCAP log (no footer: the run was killed or the file was cut short); "
        f"save what is complete with `wheelleg log recover {path} -o OUT.mcap`"
    )


def check_file(path: str | Path) -> tuple[Path, int]:
    """Refuse a missing, empty or non-MCAP file; return (path, size). Does not need a footer."""
    p = Path(path)
    if not p.exists():
        raise LogFileError(f"{p}: no such file")
    if p.is_dir():
        raise LogFileError(f"{p}: is a directory, expected an MCAP log")
    try:
        size = p.stat().st_size
        with p.open("rb") as fh:
            head = fh.read(len(MAGIC))
    except OSError as e:
        raise LogFileError(f"{p}: cannot read: {e.strerror}") from e
    if size == 0:
        raise LogFileError(f"{p}: empty file (0 bytes), not an MCAP log")
    if head != MAGIC:
        raise LogFileError(f"{p}: not an MCAP file (bad magic bytes)")
    return p, size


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


# --- chunks ----------------------------------------------------------------------------------


def parse_chunk(body: bytes) -> Chunk:
    """A Chunk record from its body (the bytes after opcode and length)."""
    return Chunk.read(ReadDataStream(io.BytesIO(body)))


def chunk_payload(chunk: Chunk, *, validate_crc: bool = False) -> bytes:
    """The decompressed records of `chunk`; with `validate_crc`, check its uncompressed CRC."""
    if chunk.compression == "zstd":
        data = _DECOMP.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise LogFileError(f"unsupported chunk compression '{chunk.compression}'")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(
            f"chunk inflates to {len(data)} bytes, its header says {chunk.uncompressed_size}"
        )
    if validate_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise ValueError(
                f"chunk CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {crc:#010x})"
            )
    return data


def iter_records(buf: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body length) of each record in a chunk's payload."""
    pos, n = 0, len(buf)
    while pos < n:
        op, length = _REC.unpack_from(buf, pos)
        start = pos + 9
        if start + length > n:
            raise ValueError(f"record at {pos} overruns its chunk")
        yield op, start, length
        pos = start + length


def iter_chunk_messages(
    buf: bytes, wanted: set[int] | None
) -> Iterator[tuple[int, int, int, bytes]]:
    """(channel id, log_time, sequence, data) of the messages in a payload, in file order."""
    for op, start, length in iter_records(buf):
        if op != Opcode.MESSAGE:
            continue
        cid, seq, log_time, _ = _MSG.unpack_from(buf, start)
        if wanted is None or cid in wanted:
            yield cid, log_time, seq, buf[start + _MSG_FIXED : start + length]


# --- sequential scan (no trust in the file's end) ---------------------------------------------


class Scanner:
    """Walk a file's records from the start without trusting its end (what `doctor` and
    `recover` use on a killed run). Iterate for ``(offset, opcode, body)``; bodies of opcodes not
    in `keep` are skipped (returned as ``b""``). Iteration stops cleanly at the first incomplete
    record; then `stop` says where and why (None: reached the footer and the closing magic) and
    `valid_bytes` how much of the file was whole.
    """

    def __init__(self, path: str | Path, *, keep: Iterable[int] | None = None) -> None:
        self.path, self.size = check_file(path)
        self._keep = None if keep is None else set(keep)
        self.stop: str | None = None
        self.valid_bytes = len(MAGIC)

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        size = self.size
        with self.path.open("rb") as fh:
            fh.seek(len(MAGIC))
            pos = len(MAGIC)
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    self.stop = (
                        f"file ends at byte {size} without a footer"
                        if not head
                        else f"incomplete record header at byte {pos}"
                    )
                    return
                op, length = _REC.unpack(head)
                if pos + 9 + length > size:
                    self.stop = (
                        f"incomplete {_opname(op)} record at byte {pos} "
                        f"({size - pos - 9} of {length} bytes present)"
                    )
                    return
                if self._keep is None or op in self._keep or op == Opcode.FOOTER:
                    body = fh.read(length)
                else:
                    fh.seek(length, io.SEEK_CUR)
                    body = b""
                yield pos, op, body
                pos += 9 + length
                self.valid_bytes = pos
                if op == Opcode.FOOTER:
                    if fh.read(len(MAGIC)) != MAGIC:
                        self.stop = f"the footer at byte {pos - 9 - length} lacks the closing magic"
                    else:
                        self.valid_bytes = pos + len(MAGIC)
                    return


def _opname(op: int) -> str:
    try:
        return Opcode(op).name.lower()
    except ValueError:
        return f"unknown (opcode {op:#x})"


# --- the reader ------------------------------------------------------------------------------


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
        if self.size < 2 * len(MAGIC) + _FOOTER_LEN:
            raise LogFileError(truncated_message(self.path))
        self._fh.seek(self.size - len(MAGIC) - _FOOTER_LEN)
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

    def _chunk_bodies(self) -> Iterator[bytes]:
        if self.summary is not None and self.summary.chunk_indexes:
            for ci in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                self._fh.seek(ci.chunk_start_offset)
                op, length = _REC.unpack(self._fh.read(9))
                if op != Opcode.CHUNK:
                    raise LogFileError(f"{self.path}: chunk index points at a {_opname(op)} record")
                yield self._fh.read(length)
            return
        if self.summary is not None:
            return
        for _, op, body in Scanner(self.path, keep=(Opcode.CHUNK,)):
            if op == Opcode.CHUNK:
                yield body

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
        return self.metadata().get("run", {})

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
        chunk_ids = None
        if self.summary is not None and self.summary.chunk_indexes:
            chunk_ids = self.summary.chunk_indexes
        try:
            for body in self._chunk_bodies_filtered(chunk_ids, wanted, start_ns, end_ns):
                buf = chunk_payload(parse_chunk(body))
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

    def _chunk_bodies_filtered(
        self, chunk_indexes: Any, wanted: set[int] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[bytes]:
        if chunk_indexes is None:
            yield from self._chunk_bodies()
            return
        for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
            if start_ns is not None and ci.message_end_time < start_ns:
                continue
            if end_ns is not None and ci.message_start_time >= end_ns:
                continue
            if wanted is not None and ci.message_index_offsets and not (
                wanted & ci.message_index_offsets.keys()
            ):
                continue
            self._fh.seek(ci.chunk_start_offset)
            op, length = _REC.unpack(self._fh.read(9))
            if op != Opcode.CHUNK:
                raise LogFileError(f"{self.path}: chunk index points at a {_opname(op)} record")
            yield self._fh.read(length)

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


__all__ = [
    "MAGIC",
    "ChannelInfo",
    "Footer",
    "LogReader",
    "Scanner",
    "check_file",
    "chunk_payload",
    "iter_chunk_messages",
    "iter_records",
    "open_log",
    "parse_chunk",
]
