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
import io
import json
from collections import Counter
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Header, Schema, Statistics

from tools.errors import LogFileError
from tools.logtools.reader import (
    READ_ERRORS,
    Scanner,
    chunk_payload,
    iter_chunk_messages,
    iter_records,
    parse_chunk,
    truncated_message,
)
from tools.output import print_json

HELP = "check structure, CRCs, counts, schemas and time order of a log"


def _read(cls: Any, body: bytes) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(body)))


try:  # a test dependency; doctor still checks everything else without it
    import jsonschema  # noqa: F401

    _HAVE_JSONSCHEMA = True
except ImportError:
    _HAVE_JSONSCHEMA = False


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


def diagnose(path: str | Path) -> dict[str, Any]:
    """Run every check: ``{"checks": [[name, ok, detail], ...], "stats": {...}, "truncated"}``."""
    scanner = Scanner(path)
    checks: list[list[Any]] = []
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    validators: dict[int, Any] = {}
    counts: Counter[int] = Counter()
    last_t: dict[int, int] = {}
    order_errors: list[str] = []
    schema_errors: list[str] = []
    crc_errors: list[str] = []
    chunk_offsets: set[int] = set()
    chunk_index_offsets: list[int] = []
    stats: Statistics | None = None
    first_op = None
    data_end = footer = False
    validated = 0
    t_min = t_max = None
    compressed = uncompressed = 0

    def on_record(op: int, body: bytes) -> None:
        if op == Opcode.SCHEMA:
            s = _read(Schema, body)
            schemas[s.id] = s
        elif op == Opcode.CHANNEL:
            c = _read(Channel, body)
            channels[c.id] = c

    for offset, op, body in scanner:
        if first_op is None:
            first_op = op
        if op == Opcode.CHUNK:
            chunk_offsets.add(offset)
            try:
                chunk = parse_chunk(body)
                buf = chunk_payload(chunk, validate_crc=True)
            except (*READ_ERRORS, LogFileError) as e:
                crc_errors.append(f"chunk at byte {offset}: {e}")
                continue
            compressed += len(chunk.data)
            uncompressed += len(buf)
            for rop, start, length in iter_records(buf):
                if rop in (Opcode.SCHEMA, Opcode.CHANNEL):
                    on_record(rop, buf[start : start + length])
            for cid, t, _, data in iter_chunk_messages(buf, None):
                counts[cid] += 1
                t_min = t if t_min is None else min(t_min, t)
                t_max = t if t_max is None else max(t_max, t)
                if t < last_t.get(cid, t):
                    topic = channels[cid].topic if cid in channels else f"channel {cid}"
                    order_errors.append(f"{topic}: {t} ns after {last_t[cid]} ns")
                last_t[cid] = t
                n = counts[cid]
                if n <= 4 or n & (n - 1) == 0:
                    ctx = (channels, schemas, validators, schema_errors)
                    validated += _validate(cid, n, data, *ctx)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            on_record(op, body)
        elif op == Opcode.STATISTICS:
            stats = _read(Statistics, body)
        elif op == Opcode.CHUNK_INDEX:
            chunk_index_offsets.append(_read(ChunkIndex, body).chunk_start_offset)
        elif op == Opcode.DATA_END:
            data_end = True
        elif op == Opcode.FOOTER:
            footer = True
        elif op == Opcode.HEADER and first_op == op:
            _read(Header, body)

    def check(name: str, ok: bool, detail: str = "") -> None:
        checks.append([name, bool(ok), detail])

    check("header", first_op == Opcode.HEADER, "first record" if first_op == Opcode.HEADER else
          f"first record is opcode {first_op}")
    check("data end", data_end, "" if data_end else "missing")
    check("footer", footer and scanner.stop is None, scanner.stop or "")
    check("summary", stats is not None, "" if stats is not None else "no statistics record")
    check("chunk CRCs", not crc_errors, f"{len(chunk_offsets)} chunks" if not crc_errors
          else "; ".join(crc_errors[:3]))
    if stats is not None:
        want = dict(stats.channel_message_counts)
        got = {cid: n for cid, n in counts.items()}
        bad = [f"channel {c}: summary {want.get(c, 0)}, found {got.get(c, 0)}"
               for c in sorted(want.keys() | got.keys()) if want.get(c, 0) != got.get(c, 0)]
        check("message counts", not bad and stats.message_count == sum(counts.values()),
              "; ".join(bad[:3]) or f"{sum(counts.values())} messages")
        check("chunk count", stats.chunk_count == len(chunk_offsets),
              f"summary {stats.chunk_count}, found {len(chunk_offsets)}")
        if counts:
            span = (stats.message_start_time, stats.message_end_time)
            check("time range", span == (t_min, t_max),
                  f"summary {span[0]}..{span[1]} ns, found {t_min}..{t_max} ns")
        stray = [o for o in chunk_index_offsets if o not in chunk_offsets]
        detail = f"{len(chunk_index_offsets)} indexes"
        detail += f", {len(stray)} point at no chunk" if stray else ""
        check("chunk indexes", not stray and len(chunk_index_offsets) == len(chunk_offsets), detail)
    check("time order", not order_errors,
          "; ".join(order_errors[:3]) or "log_time non-decreasing in every channel")
    check("schemas", not schema_errors,
          "; ".join(schema_errors[:3]) or (f"{validated} sampled messages valid" if _HAVE_JSONSCHEMA
                                           else "not checked (jsonschema is not installed)"))
    duration = (t_max - t_min) * 1e-9 if counts else 0.0
    summary = {
        "bytes": scanner.size,
        "whole_bytes": scanner.valid_bytes,
        "messages": sum(counts.values()),
        "channels": len(channels),
        "chunks": len(chunk_offsets),
        "duration_s": duration,
        "compression_ratio": uncompressed / compressed if compressed else None,
        "per_topic": {
            (channels[c].topic if c in channels else str(c)): n for c, n in sorted(counts.items())
        },
    }
    return {
        "file": str(scanner.path), "checks": checks, "stats": summary, "truncated": scanner.stop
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
