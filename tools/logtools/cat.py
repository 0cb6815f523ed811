"""`wheelleg log cat FILE [--topics T ...] [--start S] [--end S] [--format ndjson|csv]`.

ndjson (default): one object per message, in file order,
``{"topic": ..., "log_time_ns": ..., "sequence": ..., "message": {...}}`` — the message JSON is
copied from the log byte for byte. csv: exactly one topic (columns differ between topics), a
``log_time_ns`` column then the message flattened (arrays as ``field.0``, ``field.1`` ...,
nested objects as ``field.key``); the columns are those of the topic's first message.
S is seconds of log time from the log's first message; ``--end`` is exclusive.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from tools.errors import UsageError
from tools.logtools.reader import LogReader, decode_message, open_log

HELP = "print messages as ndjson or csv, filtered by topic and log time"


def time_window(log: LogReader, start_s: float | None, end_s: float | None) -> tuple[int, int]:
    """[start, end) in absolute log-time ns from seconds relative to the log start."""
    t0, t1 = log.time_range()
    for name, v in (("--start", start_s), ("--end", end_s)):
        if v is not None and (v != v or v < 0):
            raise UsageError(f"{name} {v}: expected seconds >= 0 from the log start")
    start = t0 + round(start_s * 1e9) if start_s is not None else t0
    end = t0 + round(end_s * 1e9) if end_s is not None else t1 + 1
    if end <= start:
        raise UsageError(f"--end must be after --start ({start_s} s .. {end_s} s)")
    return start, end


def flatten(value: Any, prefix: str, out: dict[str, Any]) -> None:
    """Flatten dicts (``a.b``) and lists (``a.0``) into `out`."""
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            flatten(v, f"{prefix}.{i}", out)
    else:
        out[prefix] = "" if value is None else value


def cat(
    path: str | Path,
    topics: Sequence[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    fmt: str = "ndjson",
    out: TextIO | None = None,
) -> int:
    """Write the selected messages to `out` (stdout); returns the number written."""
    out = out or sys.stdout
    if fmt not in ("ndjson", "csv"):
        raise UsageError(f"--format {fmt}: expected ndjson or csv")
    if fmt == "csv" and (not topics or len(topics) != 1):
        raise UsageError("--format csv needs exactly one --topics TOPIC (columns differ per topic)")
    n = 0
    with open_log(path) as log:
        start, end = time_window(log, start_s, end_s)
        if fmt == "ndjson":
            for ch, t, seq, data in log.messages(topics, start, end):
                body = data.decode() if ch.encoding == "json" else json.dumps(
                    decode_message(ch, data), separators=(",", ":"))
                out.write(f'{{"topic":{json.dumps(ch.topic)},"log_time_ns":{t},"sequence":{seq},'
                          f'"message":{body}}}\n')
                n += 1
            return n
        writer: csv.DictWriter | None = None
        warned = False
        for _, t, msg in log.decoded(topics, start, end):
            row: dict[str, Any] = {"log_time_ns": t}
            flatten(msg, "", row)
            if writer is None:
                writer = csv.DictWriter(out, fieldnames=list(row), extrasaction="ignore")
                writer.writeheader()
            elif not warned and row.keys() - set(writer.fieldnames):
                extra = sorted(row.keys() - set(writer.fieldnames))
                print(f"wheelleg log cat: note: columns not in the first message dropped: "
                      f"{', '.join(extra[:5])}", file=sys.stderr)
                warned = True
            writer.writerow(row)
            n += 1
    return n


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--topics", nargs="+", metavar="T", help="topics to print (default: all)")
    p.add_argument("--start", type=float, metavar="S", help="from S seconds after the log start")
    p.add_argument("--end", type=float, metavar="S", help="up to (excluding) S seconds")
    p.add_argument("--format", choices=("ndjson", "csv"), default="ndjson",
                   help="ndjson (default) or csv (one topic)")


def run(args: argparse.Namespace) -> int:
    cat(args.file, args.topics, args.start, args.end, args.format)
    return 0
