"""`wheelleg log info FILE`: what a log holds, from its summary section alone (no message scan)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode

from tools.errors import LogFileError
from tools.logtools.reader import open_log
from tools.output import print_json

HELP = "duration, channels (counts, rates), schemas, metadata, attachments — from the summary"


def check_chunk_records(path: Path, chunk_indexes: Any) -> None:
    """Every chunk the summary indexes is a chunk record of the indexed length: a cheap check
    (one 9-byte read per chunk) that finds a file damaged mid-way; the chunks' contents are
    `doctor`'s to check."""
    with path.open("rb") as fh:
        for c in chunk_indexes:
            fh.seek(c.chunk_start_offset)
            head = fh.read(9)
            if (len(head) < 9 or head[0] != Opcode.CHUNK
                    or int.from_bytes(head[1:], "little") != c.chunk_length - 9):
                raise LogFileError(
                    f"{path}: damaged: no chunk record at byte {c.chunk_start_offset} where the "
                    f"summary indexes one (`wheelleg log doctor {path}` for details)")


def log_info(path: str | Path) -> dict[str, Any]:
    """The summary of the log at `path` as a plain dict (what `info --json` prints)."""
    with open_log(path) as log:
        st = log.statistics
        if log.summary is None or st is None:
            raise LogFileError(
                f"{log.path}: the summary section is missing (the run was probably killed); "
                f"`wheelleg log recover {log.path} -o OUT.mcap` rebuilds it"
            )
        t0, t1 = log.time_range()
        duration = (t1 - t0) * 1e-9
        counts = st.channel_message_counts
        channels = []
        for cid, ch in sorted(log.channels.items()):
            n = counts.get(cid, 0)
            channels.append({
                "id": cid,
                "topic": ch.topic,
                "schema": ch.schema_name,
                "encoding": ch.encoding,
                "messages": n,
                "rate_hz": (n - 1) / duration if duration > 0 and n > 1 else None,
                "nondeterministic": sorted(ch.nondeterministic),
            })
        chunks = log.summary.chunk_indexes
        check_chunk_records(log.path, chunks)
        compressed = sum(c.compressed_size for c in chunks)
        raw = sum(c.uncompressed_size for c in chunks)
        return {
            "file": str(log.path),
            "bytes": log.size,
            "library": log.header.library,
            "start_ns": t0,
            "end_ns": t1,
            "duration_s": duration,
            "messages": st.message_count,
            "chunks": st.chunk_count,
            "compression_ratio": raw / compressed if compressed else None,
            "channels": channels,
            "schemas": sorted({s.name for s in log.summary.schemas.values()}),
            "metadata": log.metadata(),
            "attachments": [
                {"name": a.name, "media_type": a.media_type, "bytes": a.data_size}
                for a in log.summary.attachment_indexes
            ],
        }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def run(args: argparse.Namespace) -> int:
    info = log_info(args.file)
    print(f"file:        {info['file']} ({info['bytes'] / 1e6:.2f} MB, {info['library']})")
    print(f"duration:    {info['duration_s']:.3f} s of log time "
          f"({info['start_ns']} .. {info['end_ns']} ns)")
    ratio = info["compression_ratio"]
    print(f"messages:    {info['messages']} in {info['chunks']} chunks"
          + (f" (zstd ratio {ratio:.1f})" if ratio else ""))
    print("channels:")
    width = max((len(c["topic"]) for c in info["channels"]), default=5)
    for c in info["channels"]:
        rate = f"{c['rate_hz']:9.1f} Hz" if c["rate_hz"] is not None else "        - Hz"
        nd = ",".join(c["nondeterministic"])
        nd = f"  nondeterministic: {nd}" if nd else ""
        print(f"  {c['topic']:<{width}}  {c['messages']:9d} msgs {rate}  [{c['schema']}]{nd}")
    print(f"schemas:     {len(info['schemas'])} (JSON Schema, draft 2020-12)")
    for name, record in info["metadata"].items():
        print(f"metadata '{name}':")
        for k, v in record.items():
            text = v if len(v) <= 200 else v[:197] + "..."
            print(f"  {k}: {text}")
    print(f"attachments: {len(info['attachments'])}")
    for a in info["attachments"]:
        print(f"  {a['name']} ({a['media_type']}, {a['bytes']} bytes)")
    if args.json:
        print_json(info)
    return 0

