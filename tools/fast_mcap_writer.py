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

import numpy as np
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
_ENTRY = struct.Struct("<QQQ")  # a record's index entry: channel id, log time, offset in the chunk
ENTRY_BYTES = _ENTRY.size


class FastMessageIndex(MessageIndex):
    """`MessageIndex` whose entries are packed as the record holds them (u64 log time, u64
    offset, little-endian) and written in one piece (the library packs each field of each
    entry: ~1 µs per message at every chunk close); same bytes. `records` stays empty."""

    def __init__(self, channel_id: int, packed: bytes = b"") -> None:
        super().__init__(channel_id, [])
        self.packed = packed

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
        self._cb, self._stats = cb, stats
        # the chunk close is ours (level, background compression) when the internals it uses
        # are there; else the library's own
        self._own_chunks = cb is not None and stats is not None and all(
            hasattr(self, "_Writer__" + a)
            for a in ("record_builder", "stream", "index_types", "chunk_indices", "enable_crcs",
                      "flush"))
        # the appends keep the chunk's message index entries themselves (`_entries`), which
        # only our chunk close reads
        self.fast = (
            self._own_chunks
            and all(hasattr(cb, a) for a in ("record_writer", "message_indices", "num_messages"))
            and callable(getattr(self, "_Writer__maybe_finalize_chunk", None))
        )
        # the chunk in progress' index entries in record order (`_ENTRY`): grouped by channel
        # into its message indexes when it closes
        self._entries = bytearray()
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
        start, end, indices = cb.message_start_time, cb.message_end_time, self._take_indices()
        cb.reset()
        if self.background and not self._sync:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-zstd")
            self._pending = (self._pool.submit(self._compress, data), start, end, indices)
        else:
            self._write_chunk(self._compress(data), start, end, indices)

    def _take_indices(self) -> dict[int, MessageIndex]:
        """The chunk's message indexes by channel id, in the order the channels first appear in
        it, each channel's entries in record order (as the library's chunk builder keeps them),
        out of `_entries` (then emptied), and the channels' counts in the statistics."""
        cb = self._cb
        if not self._entries:
            return dict(cb.message_indices)  # the library's appends (`fast` off)
        e = np.frombuffer(self._entries, dtype="<u8").reshape(-1, 3)
        cids, first, counts = np.unique(e[:, 0], return_index=True, return_counts=True)
        order = np.argsort(first)  # the channels by first appearance
        rank = np.zeros(int(cids[-1]) + 1, dtype=np.int64)
        rank[cids[order]] = np.arange(order.size)
        pairs = e[np.argsort(rank[e[:, 0]], kind="stable"), 1:].tobytes()
        indices: dict[int, MessageIndex] = {}
        seen = self._stats.channel_message_counts
        a = 0
        for cid, k in zip(cids[order].tolist(), counts[order].tolist(), strict=True):
            indices[cid] = FastMessageIndex(cid, pairs[a : a + 16 * k])
            seen[cid] += k
            a += 16 * k
        del e
        self._entries = bytearray()
        return indices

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
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        rw = cb.record_writer
        self._entries += _ENTRY.pack(channel_id, log_time, rw.count)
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
        pack, entry, op, limit = _MSG_HEAD.pack, _ENTRY.pack, Opcode.MESSAGE, self._limit
        rw = self._cb.record_writer
        count = rw.count
        pieces: list[bytes] = []
        entries: list[bytes] = []
        first = 0  # the first message of the chunk in progress
        for k, (cid, t, data, seq) in enumerate(messages):
            entries.append(entry(cid, t, count))
            n = _MSG_FIXED + len(data)
            pieces.append(pack(op, n, cid, seq, t, t))
            pieces.append(data)
            count += n + 9  # opcode (1) + record length (8) + record
            if count > limit:  # where `append` would close the chunk: write what we have first
                self._count_times(messages, first, k + 1)
                first = k + 1
                self._entries += b"".join(entries)
                entries.clear()
                rw.write(b"".join(pieces))
                pieces.clear()
                self._Writer__maybe_finalize_chunk()
                count = rw.count
        if pieces:
            self._count_times(messages, first, len(messages))
            self._entries += b"".join(entries)
            rw.write(b"".join(pieces))

    @property
    def chunk_bytes(self) -> int:
        """Bytes of records in the chunk in progress (where the next record starts)."""
        return self._cb.record_writer.count

    @property
    def room(self) -> int:
        """Bytes of records the chunk in progress takes before `append` would close it."""
        return self._limit - self._cb.record_writer.count

    def append_records(self, data: Any, entries: Any, lo: int, hi: int, n: int) -> None:
        """Add `n` message records already packed into `data` (bytes-like), as `append` of each
        would: same bytes, indexes, statistics and chunk close. `entries` = their index entries
        in record order (`ENTRY_BYTES` each: u64 channel id, log time, offset in the chunk;
        little-endian); `lo`, `hi` = the least and greatest log time. The caller cuts the
        records where `append` would close the chunk (`room`): `data` starts where the chunk in
        progress ends, and only its last record may take the chunk past its size."""
        self._entries += entries
        self._count_range(lo, hi, n)
        rw = self._cb.record_writer
        rw.write(data)
        if rw.count > self._limit:
            self._Writer__maybe_finalize_chunk()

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
