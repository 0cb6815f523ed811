"""`mcap.writer.Writer` with a message append cheap enough for the recorder's hot path.

The library's `Writer.add_message` spends ≈4 µs of Python per message, which at ≈70 messages per
whole-robot cycle would eat most of the cycle budget (DESIGN.md), so `FastWriter.append` adds the
message record to the library's own chunk builder in one ``struct.pack`` and leaves everything else
(chunking, compression, indexes, statistics, summary) to the library. It checks the library
internals it touches when constructed and falls back to ``add_message`` if they ever change; a test
keeps both paths byte-identical. Figures: ``wheelleg bench log``.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

ZSTD_LEVEL = 1
"""zstd level of the chunks. On a whole-robot chunk (1 MiB of JSON frames and telemetry) level 1
takes 1.9 ms where the library's default 3 takes 3.4 ms, and compresses it better (6.8:1 against
6.4:1); the zstd frame format is the same, every reader decompresses either."""

_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MSG_FIXED = 22  # channel(2) + sequence(4) + log_time(8) + publish_time(8)
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel, entries' bytes
_ENTRY = struct.Struct("<QQ")  # a message index entry: log time, offset in the chunk


class FastMessageIndex(MessageIndex):
    """`MessageIndex` whose entries are kept packed as the record holds them (u64 log time, u64
    offset, little-endian): appended without a tuple per message, extended by a whole packed
    batch, written in one piece (the library packs each field of each entry: ~1 µs per message
    at every chunk close); same bytes. `records` stays empty."""

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id, [])
        self.packed = bytearray()

    def write(self, stream: Any) -> None:
        packed = self.packed
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(packed), self.channel_id,
                                      len(packed)) + packed)


class FastWriter(Writer):
    """A zstd-chunked `Writer` with `append` (see the module docstring); `background=False`
    compresses every chunk in the calling thread."""

    # the library's own chunk close, for a library whose internals differ from those ours uses
    _library_finalize_chunk = Writer.__dict__.get("_Writer__finalize_chunk")

    def __init__(self, stream: Any, *, chunk_size: int, background: bool = True) -> None:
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
        # the chunk close is ours (level, background compression) when the internals it uses
        # are there; else the library's own
        self._own_chunks = cb is not None and stats is not None and all(
            hasattr(self, "_Writer__" + a)
            for a in ("record_builder", "stream", "index_types", "chunk_indices", "enable_crcs",
                      "flush"))
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self.background = background and self._own_chunks
        self._pool: ThreadPoolExecutor | None = None
        self._pending: tuple[Future, int, int, dict] | None = None
        self._sync = False  # in flush/finish: every chunk on the stream before they return

    # -- chunk closes ------------------------------------------------------------------------
    def _compress(self, data: bytes) -> tuple[bytes, int, int]:
        crc = zlib.crc32(data) if self._Writer__enable_crcs else 0  # type: ignore[attr-defined]
        return self._compressor.compress(data), crc, len(data)

    def _Writer__finalize_chunk(self) -> None:
        """The library's chunk close at `ZSTD_LEVEL`; with `background` a chunk closed by size is
        compressed in a worker thread and written at the next chunk close, flush or finish (the
        same bytes in the same order: nothing else reaches the stream in between)."""
        if not self._own_chunks:
            self._library_finalize_chunk()
            return
        self._write_pending()
        cb = self._cb
        if cb.num_messages == 0:
            return
        self._stats.chunk_count += 1
        data = cb.end()
        start, end, indices = cb.message_start_time, cb.message_end_time, dict(cb.message_indices)
        cb.reset()
        if self.background and not self._sync:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-zstd")
            self._pending = (self._pool.submit(self._compress, data), start, end, indices)
        else:
            self._write_chunk(self._compress(data), start, end, indices)

    def _write_pending(self) -> None:
        if self._pending is not None:
            future, start, end, indices = self._pending
            self._pending = None
            self._write_chunk(future.result(), start, end, indices)

    def _write_chunk(self, packed: tuple[bytes, int, int], start: int, end: int,
                     indices: dict) -> None:
        """The chunk record, its message indexes and its chunk index, as the library writes
        them."""
        data, crc, size = packed
        rb, stream = self._Writer__record_builder, self._Writer__stream  # type: ignore[attr-defined]
        flush = self._Writer__flush  # type: ignore[attr-defined]
        chunk = Chunk(compression="zstd", data=data, message_start_time=start,
                      message_end_time=end, uncompressed_crc=crc, uncompressed_size=size)
        flush()
        chunk_start = stream.tell()
        chunk.write(rb)
        index = ChunkIndex(message_start_time=start, message_end_time=end,
                           chunk_start_offset=chunk_start, chunk_length=rb.count,
                           message_index_offsets={}, message_index_length=0,
                           compression="zstd", compressed_size=len(data),
                           uncompressed_size=size)
        flush()
        index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for cid, mi in indices.items():
                index.message_index_offsets[cid] = index_start + rb.count
                mi.write(rb)
        index.message_index_length = rb.count
        flush()
        self._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]

    @contextmanager
    def _synchronous(self) -> Iterator[None]:
        """Every chunk closed inside is on the stream before the block ends."""
        self._sync = True
        try:
            yield
        finally:
            self._sync = False

    def flush(self) -> None:
        with self._synchronous():
            super().flush()

    def finish(self) -> None:
        try:
            with self._synchronous():
                super().finish()
        finally:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None

    def add_attachment(self, *args: Any, **kw: Any) -> None:
        self._write_pending()
        super().add_attachment(*args, **kw)

    def add_metadata(self, *args: Any, **kw: Any) -> None:
        self._write_pending()
        super().add_metadata(*args, **kw)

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
            index = cb.message_indices[channel_id] = FastMessageIndex(channel_id)
        rw = cb.record_writer
        index.packed += _ENTRY.pack(log_time, rw.count)
        cb.num_messages += 1
        rw.write(
            _MSG_HEAD.pack(
                Opcode.MESSAGE, _MSG_FIXED + len(data), channel_id, sequence, log_time, log_time
            )
            + data
        )
        if rw.count > self._limit:
            self._Writer__maybe_finalize_chunk()

    def append_many(self, messages: list[tuple[int, int, bytes, int]]) -> None:
        """`append(channel_id, log_time, data, sequence)` of each message in order, in one call:
        the records are packed and written as one buffer (the chunk still closes where `append`
        closes it), so the file's bytes are those of the `append` loop."""
        if not self.fast:
            for cid, t, data, seq in messages:
                self.add_message(cid, t, data, t, seq)
            return
        cb = self._cb
        counts, indices = self._stats.channel_message_counts, cb.message_indices
        pack, entry, op, limit = _MSG_HEAD.pack, _ENTRY.pack, Opcode.MESSAGE, self._limit
        rw = cb.record_writer
        count = rw.count
        pieces: list[bytes] = []
        first = 0  # the first message of the chunk in progress
        for k, (cid, t, data, seq) in enumerate(messages):
            counts[cid] += 1
            index = indices.get(cid)
            if index is None:
                index = indices[cid] = FastMessageIndex(cid)
            index.packed += entry(t, count)
            n = _MSG_FIXED + len(data)
            pieces.append(pack(op, n, cid, seq, t, t))
            pieces.append(data)
            count += n + 9  # opcode (1) + record length (8) + record
            if count > limit:  # where `append` would close the chunk: write what we have first
                self._count_times(messages, first, k + 1)
                first = k + 1
                rw.write(b"".join(pieces))
                pieces.clear()
                self._Writer__maybe_finalize_chunk()
                count = rw.count
        if pieces:
            self._count_times(messages, first, len(messages))
            rw.write(b"".join(pieces))

    @property
    def chunk_bytes(self) -> int:
        """Bytes of records in the chunk in progress (where the next record starts)."""
        return self._cb.record_writer.count

    @property
    def room(self) -> int:
        """Bytes of records the chunk in progress takes before `append` would close it."""
        return self._limit - self._cb.record_writer.count

    def append_records(self, data: Any, spans: list[tuple[int, int]], index: Any,
                       lo: int, hi: int) -> bool:
        """Add message records already packed into `data` (bytes-like), as `append` of each
        would: same bytes, indexes and statistics. `spans` = (channel id, records) per channel;
        `index` = the records' message index entries packed as the index holds them (u64 log
        time, u64 offset in the chunk, little-endian), grouped by channel in the order of
        `spans` (each channel's in record order); `lo`, `hi` = the least and greatest log time.
        Only when `data` starts where the chunk in progress ends and fits in it (`append` would
        not close it in between): else False and nothing is added."""
        rw = self._cb.record_writer
        if not self.fast or not spans or len(data) + rw.count > self._limit:
            return False
        counts, indices = self._stats.channel_message_counts, self._cb.message_indices
        a = n = 0
        for cid, k in spans:
            counts[cid] += k
            ix = indices.get(cid)
            if ix is None:
                ix = indices[cid] = FastMessageIndex(cid)
            b = a + 16 * k
            ix.packed += index[a:b]
            a = b
            n += k
        self._count_range(lo, hi, n)
        rw.write(data)
        return True

    def _count_times(self, messages: list[tuple[int, int, bytes, int]], a: int, b: int) -> None:
        """The statistics' and the chunk's message count and time range after `messages[a:b]`
        (the min/max `append` keeps message by message, once per chunk)."""
        if a >= b:
            return
        ts = [m[1] for m in messages[a:b]]
        self._count_range(min(ts), max(ts), b - a)

    def _count_range(self, lo: int, hi: int, n: int) -> None:
        """`n` more messages with log times in [lo, hi] in the statistics and the chunk."""
        st, cb = self._stats, self._cb
        if st.message_count == 0 or lo < st.message_start_time:
            st.message_start_time = lo
        if hi > st.message_end_time:
            st.message_end_time = hi
        st.message_count += n
        if cb.num_messages == 0 or lo < cb.message_start_time:
            cb.message_start_time = lo
        if hi > cb.message_end_time:
            cb.message_end_time = hi
        cb.num_messages += n
