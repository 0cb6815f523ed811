"""`wheelleg log recover FILE -o OUT`: turn what a killed run left into a valid, indexed log.

Reads FILE record by record (`Scanner`) up to the first incomplete one and rewrites, with the mcap
Writer, everything that is whole: the header's library, the metadata records, the attachments and
every complete chunk whose CRC holds (its schemas, channels and messages, with their original
log/publish times and sequence numbers). The recorder writes metadata and attachments before the
first chunk and closes a chunk at every flush period, so a killed run loses at most the chunk that
was being filled. OUT is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from tools.atomic_file import atomic_output
from tools.errors import LogFileError, UsageError
from tools.logtools.mcap_records import (
    READ_ERRORS,
    chunk_payload,
    iter_records,
    opname,
    parse_chunk,
)
from tools.logtools.scanner import Scanner
from tools.output import print_json

HELP = "rewrite a killed run's log into a valid file (complete chunks, metadata, attachments)"


def _read(cls: Any, body: bytes, *args: Any) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(body)), *args)


class _Rewriter:
    """Feeds records to a Writer, renumbering schemas and channels as it registers them."""

    def __init__(self, writer: Writer) -> None:
        self.w = writer
        self.schemas: dict[int, Schema] = {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.messages = 0
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.counts = {"chunks": 0, "metadata": 0, "attachments": 0}
        self.skipped: list[str] = []  # records that did not read, with where and why

    def top_level(self, op: int, body: bytes) -> None:
        """Copy one record found outside a chunk (a chunk: every record inside it)."""
        if op == Opcode.CHUNK:
            buf = chunk_payload(parse_chunk(body), validate_crc=True)
            for rop, start, length in iter_records(buf):
                self.record(rop, buf[start : start + length])
            self.counts["chunks"] += 1
        elif op == Opcode.METADATA:
            m = _read(Metadata, body)
            self.w.add_metadata(m.name, dict(m.metadata))
            self.counts["metadata"] += 1
        elif op == Opcode.ATTACHMENT:
            a = _read(Attachment, body)
            self.w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            self.counts["attachments"] += 1
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            self.record(op, body)

    def record(self, op: int, body: bytes) -> None:
        if op == Opcode.SCHEMA:
            s = _read(Schema, body)
            self.schemas.setdefault(s.id, s)
        elif op == Opcode.CHANNEL:
            c = _read(Channel, body)
            if c.id in self.channel_ids:
                return
            sid = 0
            if c.schema_id:
                if c.schema_id not in self.schemas:
                    raise ValueError(f"channel {c.topic} refers to missing schema {c.schema_id}")
                if c.schema_id not in self.schema_ids:
                    s = self.schemas[c.schema_id]
                    new = self.w.register_schema(s.name, s.encoding, s.data)
                    self.schema_ids[c.schema_id] = new
                sid = self.schema_ids[c.schema_id]
            self.channel_ids[c.id] = self.w.register_channel(
                c.topic, c.message_encoding, sid, dict(c.metadata)
            )
        elif op == Opcode.MESSAGE:
            m = _read(Message, body, len(body))
            cid = self.channel_ids.get(m.channel_id)
            if cid is None:
                raise ValueError(f"message on channel {m.channel_id} before its channel record")
            self.w.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
            self.messages += 1
            self.t_min = m.log_time if self.t_min is None else min(self.t_min, m.log_time)
            self.t_max = m.log_time if self.t_max is None else max(self.t_max, m.log_time)


def recover(path: str | Path, out: str | Path) -> dict[str, Any]:
    """Rewrite the whole part of `path` into `out`; returns what was saved and lost."""
    src, dst = Path(path), Path(out)
    if src.resolve() == dst.resolve():
        raise UsageError(f"{dst}: the output must not be the input file")
    scanner = Scanner(src)
    with atomic_output(dst) as fh:
        rw = _copy_whole_records(scanner, fh)
    return {
        "input": str(src),
        "output": str(dst),
        "complete": scanner.stop is None,
        "lost": scanner.stop,
        "skipped": rw.skipped,
        "messages": rw.messages,
        "channels": len(rw.channel_ids),
        **rw.counts,
        "start_ns": rw.t_min,
        "end_ns": rw.t_max,
        "span_s": (rw.t_max - rw.t_min) * 1e-9 if rw.messages else 0.0,
        "input_bytes": scanner.size,
        "whole_bytes": scanner.valid_bytes,
        "output_bytes": dst.stat().st_size,
    }


def _copy_whole_records(scanner: Scanner, fh: Any) -> _Rewriter:
    """Every whole record the scanner reaches, through a new Writer on `fh` (finished)."""
    rw: _Rewriter | None = None
    for offset, op, body in scanner:
        if rw is None:
            library = _read(Header, body).library if op == Opcode.HEADER else ""
            writer = Writer(fh, compression=CompressionType.ZSTD)
            writer.start(profile="", library=library or "wheelleg-recover")
            rw = _Rewriter(writer)
            if op == Opcode.HEADER:
                continue
        try:
            rw.top_level(op, body)
        except (*READ_ERRORS, LogFileError) as e:
            rw.skipped.append(f"{opname(op)} at byte {offset}: {e}")
    if rw is None:
        raise LogFileError(f"{scanner.path}: nothing to recover (no record after the magic)")
    rw.w.finish()
    return rw


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log left by a killed run")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="the repaired log")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def run(args: argparse.Namespace) -> int:
    r = recover(args.file, args.output)
    span = (
        f"log time {r['start_ns'] * 1e-9:.3f} .. {r['end_ns'] * 1e-9:.3f} s ({r['span_s']:.3f} s)"
        if r["messages"] else "no messages"
    )
    pct = 100.0 * r["whole_bytes"] / r["input_bytes"]
    print(f"{r['output']}: saved {r['messages']} messages on {r['channels']} channels, {span}; "
          f"{r['chunks']} chunks, {r['metadata']} metadata, {r['attachments']} attachments")
    print(f"  used {r['whole_bytes']} of {r['input_bytes']} bytes ({pct:.1f}%); "
          + ("the input was complete" if r["complete"] else f"lost: {r['lost']}"))
    for s in r["skipped"]:
        print(f"  skipped corrupt {s}")
    if args.json:
        print_json(r)
    return 0
