"""MCAP at the level of records: the file checks, chunk bodies and the records inside them.

What every reader of a wheelleg log shares (`LogReader`, `Scanner`, `doctor`, `recover`): a
missing, empty or non-MCAP file refused in one `LogFileError` line; a chunk's payload inflated (and
its CRC checked on request); its records and messages walked with one ``struct.unpack_from`` per
record instead of the library's per-field stream reads.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Chunk

from tools.errors import LogFileError

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_MSG = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time
_DECOMP = zstandard.ZstdDecompressor()

READ_ERRORS = (McapError, zstandard.ZstdError, struct.error, UnicodeDecodeError, ValueError)
"""What the mcap library and the decoders raise on a corrupt file."""


def truncated_message(path: Path) -> str:
    """The one line for a log without a footer (a killed run), with the way to save it."""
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


def opname(op: int) -> str:
    """A record's opcode as a word (``chunk``), or ``unknown (opcode 0x..)``."""
    try:
        return Opcode(op).name.lower()
    except ValueError:
        return f"unknown (opcode {op:#x})"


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
        op, length = RECORD_HEAD.unpack_from(buf, pos)
        start = pos + RECORD_HEAD.size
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
            yield cid, log_time, seq, buf[start + _MSG.size : start + length]
