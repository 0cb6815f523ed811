"""`wheelleg log doctor FILE`: is this log whole and self-consistent?

One sequential pass over the records (`Scanner`, which never trusts the file's end) checks:
header first; data end, summary (statistics) and footer present; every chunk inflates to its
stated size with a matching CRC; per-channel message counts, chunk count and time range agree with
the statistics; every chunk index points at a chunk; log_time never decreases within a channel;
a sample of each channel's messages (the first four, then every power of two) validates against
its JSON Schema. Exit 0 when every check passes, 1 otherwise; a truncated file gets its findings
and then the one-line truncation error (exit 2).
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
from collections import Counter
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Header, Schema, Statistics

from tools.errors import LogFileError
from tools.logtools.mcap_records import (
    READ_ERRORS,
    chunk_payload,
    iter_chunk_messages,
    iter_records,
    parse_chunk,
    truncated_message,
)
from tools.logtools.scanner import Scanner
from tools.output import print_json

HELP = "check structure, CRCs, counts, schemas and time order of a log"


def _read(cls: Any, body: bytes) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(body)))


# a test dependency; doctor still checks everything else without it (found, not imported:
# every `wheelleg` command imports this module to build its parser)
_HAVE_JSONSCHEMA = importlib.util.find_spec("jsonschema") is not None


def _validator(schema_record: Schema | None) -> Any:
    if schema_record is None:
        return None
    if schema_record.encoding == "protobuf":
        from tools.logtools.protobuf import decoder

        try:
            return _Protobuf(decoder(schema_record.name, schema_record.data))
        except LogFileError as e:
            return e
    try:
        import jsonschema
    except ImportError:  # a test dependency; doctor still checks everything else
        return None
    try:
        schema = json.loads(schema_record.data)
        return jsonschema.Draft202012Validator(schema)
    except (ValueError, jsonschema.SchemaError) as e:
        return e


class _Protobuf:
    """A protobuf channel's check: every message decodes with the channel's descriptor."""

    def __init__(self, decode: Any) -> None:
        self.decode = decode

    def iter_errors(self, data: bytes) -> list[Any]:
        from google.protobuf.message import DecodeError

        try:
            self.decode(data)
        except DecodeError as e:
            return [ValueError(f"does not decode: {e}")]
        return []


class _Survey:
    """What one pass over the records found: the facts every check reads."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.validators: dict[int, Any] = {}
        self.counts: Counter[int] = Counter()
        self.last_t: dict[int, int] = {}
        self.order_errors: list[str] = []
        self.schema_errors: list[str] = []
        self.crc_errors: list[str] = []
        self.chunk_offsets: set[int] = set()
        self.chunk_index_offsets: list[int] = []
        self.stats: Statistics | None = None
        self.first_op: int | None = None
        self.data_end = self.footer = False
        self.validated = 0
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.compressed = self.uncompressed = 0

    def record(self, offset: int, op: int, body: bytes) -> None:
        """Take in one top-level record."""
        if self.first_op is None:
            self.first_op = op
        if op == Opcode.CHUNK:
            self.chunk(offset, body)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            self.definition(op, body)
        elif op == Opcode.STATISTICS:
            self.stats = _read(Statistics, body)
        elif op == Opcode.CHUNK_INDEX:
            self.chunk_index_offsets.append(_read(ChunkIndex, body).chunk_start_offset)
        elif op == Opcode.DATA_END:
            self.data_end = True
        elif op == Opcode.FOOTER:
            self.footer = True
        elif op == Opcode.HEADER and self.first_op == op:
            _read(Header, body)

    def definition(self, op: int, body: bytes) -> None:
        if op == Opcode.SCHEMA:
            s = _read(Schema, body)
            self.schemas[s.id] = s
        elif op == Opcode.CHANNEL:
            c = _read(Channel, body)
            self.channels[c.id] = c

    def chunk(self, offset: int, body: bytes) -> None:
        self.chunk_offsets.add(offset)
        try:
            chunk = parse_chunk(body)
            buf = chunk_payload(chunk, validate_crc=True)
        except (*READ_ERRORS, LogFileError) as e:
            self.crc_errors.append(f"chunk at byte {offset}: {e}")
            return
        self.compressed += len(chunk.data)
        self.uncompressed += len(buf)
        for rop, start, length in iter_records(buf):
            if rop in (Opcode.SCHEMA, Opcode.CHANNEL):
                self.definition(rop, buf[start : start + length])
        for cid, t, _, data in iter_chunk_messages(buf, None):
            self.message(cid, t, data)

    def message(self, cid: int, t: int, data: bytes) -> None:
        self.counts[cid] += 1
        self.t_min = t if self.t_min is None else min(self.t_min, t)
        self.t_max = t if self.t_max is None else max(self.t_max, t)
        if t < self.last_t.get(cid, t):
            topic = self.channels[cid].topic if cid in self.channels else f"channel {cid}"
            self.order_errors.append(f"{topic}: {t} ns after {self.last_t[cid]} ns")
        self.last_t[cid] = t
        n = self.counts[cid]
        if n <= 4 or n & (n - 1) == 0:  # the first four, then every power of two
            ctx = (self.channels, self.schemas, self.validators, self.schema_errors)
            self.validated += _validate(cid, n, data, *ctx)


def diagnose(path: str | Path) -> dict[str, Any]:
    """Run every check: ``{"checks": [[name, ok, detail], ...], "stats": {...}, "truncated"}``."""
    scanner = Scanner(path)
    sv = _Survey()
    for offset, op, body in scanner:
        sv.record(offset, op, body)
    return {"file": str(scanner.path), "checks": _structure_checks(sv, scanner.stop)
            + _summary_checks(sv) + _content_checks(sv), "stats": _stats(sv, scanner),
            "truncated": scanner.stop}


def _structure_checks(sv: _Survey, stop: str | None) -> list[list[Any]]:
    first = sv.first_op
    return [
        ["header", first == Opcode.HEADER,
         "first record" if first == Opcode.HEADER else f"first record is opcode {first}"],
        ["data end", sv.data_end, "" if sv.data_end else "missing"],
        ["footer", sv.footer and stop is None, stop or ""],
        ["summary", sv.stats is not None, "" if sv.stats is not None else "no statistics record"],
        ["chunk CRCs", not sv.crc_errors, f"{len(sv.chunk_offsets)} chunks" if not sv.crc_errors
         else "; ".join(sv.crc_errors[:3])],
    ]


def _summary_checks(sv: _Survey) -> list[list[Any]]:
    """The statistics and chunk indexes against what the scan counted."""
    stats, counts, chunks = sv.stats, sv.counts, sv.chunk_offsets
    if stats is None:
        return []
    want = dict(stats.channel_message_counts)
    bad = [f"channel {c}: summary {want.get(c, 0)}, found {counts.get(c, 0)}"
           for c in sorted(want.keys() | counts.keys()) if want.get(c, 0) != counts.get(c, 0)]
    out = [["message counts", not bad and stats.message_count == sum(counts.values()),
            "; ".join(bad[:3]) or f"{sum(counts.values())} messages"],
           ["chunk count", stats.chunk_count == len(chunks),
            f"summary {stats.chunk_count}, found {len(chunks)}"]]
    if counts:
        span = (stats.message_start_time, stats.message_end_time)
        out.append(["time range", span == (sv.t_min, sv.t_max),
                    f"summary {span[0]}..{span[1]} ns, found {sv.t_min}..{sv.t_max} ns"])
    stray = [o for o in sv.chunk_index_offsets if o not in chunks]
    detail = f"{len(sv.chunk_index_offsets)} indexes"
    detail += f", {len(stray)} point at no chunk" if stray else ""
    out.append(["chunk indexes", not stray and len(sv.chunk_index_offsets) == len(chunks), detail])
    return out


def _content_checks(sv: _Survey) -> list[list[Any]]:
    sampled = (f"{sv.validated} sampled messages valid" if _HAVE_JSONSCHEMA
               else "not checked (jsonschema is not installed)")
    return [
        ["time order", not sv.order_errors,
         "; ".join(sv.order_errors[:3]) or "log_time non-decreasing in every channel"],
        ["schemas", not sv.schema_errors, "; ".join(sv.schema_errors[:3]) or sampled],
    ]


def _stats(sv: _Survey, scanner: Scanner) -> dict[str, Any]:
    channels, counts = sv.channels, sv.counts
    return {
        "bytes": scanner.size,
        "whole_bytes": scanner.valid_bytes,
        "messages": sum(counts.values()),
        "channels": len(channels),
        "chunks": len(sv.chunk_offsets),
        "duration_s": (sv.t_max - sv.t_min) * 1e-9 if counts else 0.0,
        "compression_ratio": sv.uncompressed / sv.compressed if sv.compressed else None,
        "per_topic": {
            (channels[c].topic if c in channels else str(c)): n for c, n in sorted(counts.items())
        },
    }


def _validate(cid: int, n: int, data: bytes, channels: dict, schemas: dict, validators: dict,
              errors: list[str]) -> int:
    ch = channels.get(cid)
    if ch is None:
        errors.append(f"message on channel {cid} before its channel record")
        return 0
    if cid not in validators:
        validators[cid] = _validator(schemas.get(ch.schema_id))
    v = validators[cid]
    if v is None:
        return 0
    if isinstance(v, Exception):
        errors.append(f"{ch.topic}: schema unusable: {v}")
        validators[cid] = None
        return 0
    if isinstance(v, _Protobuf):
        bad = v.iter_errors(data)
        if bad:
            errors.append(f"{ch.topic} message {n}: {bad[0]}")
        return 1
    try:
        msg = json.loads(data)
    except ValueError as e:
        errors.append(f"{ch.topic} message {n}: not JSON: {e}")
        return 0
    err = next(iter(v.iter_errors(msg)), None)
    if err is not None:
        where = "/".join(str(p) for p in err.absolute_path) or "<root>"
        errors.append(f"{ch.topic} message {n}: {where}: {err.message[:120]}")
        return 0
    return 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def run(args: argparse.Namespace) -> int:
    res = diagnose(args.file)
    for name, ok, detail in res["checks"]:
        print(f"  {'ok  ' if ok else 'FAIL'}  {name:15s} {detail}")
    s = res["stats"]
    ratio = f", zstd ratio {s['compression_ratio']:.1f}" if s["compression_ratio"] else ""
    print(f"{res['file']}: {s['messages']} messages on {s['channels']} channels in {s['chunks']} "
          f"chunks, {s['duration_s']:.3f} s of log time, {s['bytes']} bytes{ratio}")
    if args.json:
        print_json(res)
    if res["truncated"]:
        raise LogFileError(truncated_message(Path(args.file)))
    return 0 if all(ok for _, ok, _ in res["checks"]) else 1
