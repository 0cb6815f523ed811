"""`wheelleg log cat FILE [--topics T ...] [--start S] [--end S] [--format ndjson|csv]`.

ndjson (default): one object per message, in file order,
``{"topic": ..., "log_time_ns": ..., "sequence": ..., "message": {...}}`` — the message JSON is
copied from the log byte for byte (protobuf channels decoded). csv of one topic: a
``log_time_ns`` column then the message flattened (arrays as ``field.0``, ``field.1`` ...,
nested objects as ``field.key``); the columns are those of the topic's first message. csv of
several topics: ``log_time_ns``, ``topic``, then ``<topic>.<field>`` columns for every topic, one
row per message. Topics: names, globs or ``re:`` patterns (`tools.logtools.topicsel`).
``--start``/``--end``: seconds from the log's first message, epoch ns or RFC 3339; ``--end`` is
exclusive.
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
from tools.logtools.timebase import parse_log_time

HELP = "print messages as ndjson or csv, filtered by topic and log time"


def time_window(
    log: LogReader, start: float | str | None, end: float | str | None
) -> tuple[int, int]:
    """[start, end) in absolute log-time ns. Each bound: seconds from the log start (a number or
    its text), epoch ns (an integer of 16+ digits) or RFC 3339 (`tools.logtools.timebase`)."""
    t0, t1 = log.time_range()

    def bound(name: str, v: float | str | None, default: int) -> int:
        if v is None:
            return default
        return parse_log_time(v if isinstance(v, str) else repr(float(v)), t0, name)

    lo, hi = bound("--start", start, t0), bound("--end", end, t1 + 1)
    if hi <= lo:
        raise UsageError(f"--end must be after --start ({start} .. {end})")
    return lo, hi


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
    start_s: float | str | None = None,
    end_s: float | str | None = None,
    fmt: str = "ndjson",
    out: TextIO | None = None,
) -> int:
    """Write the selected messages to `out` (stdout); returns the number written."""
    out = out or sys.stdout
    if fmt not in ("ndjson", "csv"):
        raise UsageError(f"--format {fmt}: expected ndjson or csv")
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
        ids = log.resolve_topics(topics)
        chosen = [c.topic for c in log.channels.values() if ids is None or c.id in ids]
        if len(chosen) == 1:
            return _csv_one(log, chosen, start, end, out)
        return _csv_many(log, chosen, start, end, out)


def _csv_one(log: LogReader, topics: list[str], start: int, end: int, out: TextIO) -> int:
    """One topic: ``log_time_ns`` then the message's flattened fields."""
    writer: csv.DictWriter | None = None
    warned = False
    n = 0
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


def _csv_many(log: LogReader, topics: list[str], start: int, end: int, out: TextIO) -> int:
    """Several topics: one row per message, ``log_time_ns``, ``topic``, then ``topic.field``
    columns of every topic (from each topic's first message), empty for the other topics."""
    columns: dict[str, list[str]] = {}
    for ch, _, msg in log.decoded(topics, start, end):
        if ch.topic not in columns:
            row: dict[str, Any] = {}
            flatten(msg, "", row)
            columns[ch.topic] = list(row)
            if len(columns) == len(topics):
                break
    order = [t for t in topics if t in columns]
    names = ["log_time_ns", "topic"] + [f"{t}.{c}" for t in order for c in columns[t]]
    writer = csv.DictWriter(out, fieldnames=names, extrasaction="ignore")
    writer.writeheader()
    n = 0
    for ch, t, msg in log.decoded(topics, start, end):
        flat: dict[str, Any] = {}
        flatten(msg, "", flat)
        row = {f"{ch.topic}.{k}": v for k, v in flat.items()}
        row["log_time_ns"], row["topic"] = t, ch.topic
        writer.writerow(row)
        n += 1
    return n


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--topics", nargs="+", metavar="T",
                   help="topics to print: names, globs (/fw/leg*/control) or re:REGEX "
                        "(default: all)")
    p.add_argument("--start", metavar="T", help="from T: seconds after the log start, "
                   "epoch ns or RFC 3339")
    p.add_argument("--end", metavar="T", help="up to (excluding) T, same forms")
    p.add_argument("--format", choices=("ndjson", "csv"), default="ndjson",
                   help="ndjson (default) or csv (several topics: topic.field columns)")


def run(args: argparse.Namespace) -> int:
    cat(args.file, args.topics, args.start, args.end, args.format)
    return 0
