"""`wheelleg log candump FILE [-o OUT.log]`: the raw frames in `candump -L` format.

``(SECONDS.MICROS) BUS ID#DATA`` with the frame's bus timestamp (sim time, 6 decimals), upper-case
hex, standard ids padded to 3 digits and extended ids (> 0x7FF) to 8 — what can-utils' `canplayer`
and ``python -m cantools decode DBC < OUT.log`` read. The log format has no direction mark, so
``--direction`` selects tx (sent by the firmware) or rx frames; both by default.
Frames of all buses come out merged in time order (each bus is already in order in the log).
"""

from __future__ import annotations

import argparse
import heapq
import json
import sys
from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path

from tools.atomic_file import atomic_output
from tools.errors import LogFileError, UsageError
from tools.logtools.reader import open_log

HELP = "export the CAN frames in candump -L format (for cantools decode, canplayer)"


def format_frame(t_ns: int, bus: str, can_id: int, data_hex: str) -> str:
    """One candump -L line."""
    ident = f"{can_id:03X}" if can_id <= 0x7FF else f"{can_id:08X}"
    sec, us = t_ns // 1_000_000_000, t_ns % 1_000_000_000 // 1000
    return f"({sec}.{us:06d}) {bus} {ident}#{data_hex.upper()}"


def candump_lines(
    path: str | Path, buses: Sequence[str] | None = None, direction: str | None = None
) -> Iterator[str]:
    """candump -L lines of the log's frames, merged across buses in (time, file) order."""
    with open_log(path) as log:
        can_topics = {t: c for t, c in log.topics().items() if t.startswith("/can/")}
        if buses:
            missing = [b for b in buses if f"/can/{b}" not in can_topics]
            if missing:
                known = ", ".join(t[5:] for t in sorted(can_topics)) or "none"
                raise UsageError(f"no bus '{missing[0]}' in {path} (buses: {known})")
            can_topics = {f"/can/{b}": can_topics[f"/can/{b}"] for b in buses}
        if not can_topics:
            return
        counts = log.statistics.channel_message_counts if log.statistics else None
        remaining = {c.id: counts.get(c.id, 0) for c in can_topics.values()} if counts else None
        queues: dict[int, deque[tuple[int, int, str]]] = {
            c.id: deque() for c in can_topics.values()
        }
        active = {cid for cid, n in (remaining or {}).items() if n > 0}
        order = 0
        for ch, t, _, data in log.messages(list(can_topics)):
            try:
                f = json.loads(data)
                keep = direction is None or f["dir"] == direction
                line = format_frame(t, f["bus"], f["id"], f["data"]) if keep else ""
            except (ValueError, KeyError, TypeError) as e:
                raise LogFileError(f"{path}: {ch.topic} at {t} ns is not a CAN frame: {e}") from e
            queues[ch.id].append((t, order, line))
            order += 1
            if remaining is None:
                continue
            remaining[ch.id] -= 1
            if remaining[ch.id] == 0:
                active.discard(ch.id)
            # emit while every bus that still has frames coming has one queued: no later frame
            # can be earlier than the smallest head (each bus is non-decreasing in time)
            while active and all(queues[c] for c in active):
                cid = min((c for c in queues if queues[c]), key=lambda c: queues[c][0][:2])
                item = queues[cid].popleft()
                if item[2]:
                    yield item[2]
        for _, _, line in heapq.merge(*queues.values()):
            if line:
                yield line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("-o", "--output", metavar="OUT.log", help="write here instead of stdout")
    p.add_argument("--bus", nargs="+", metavar="BUS", help="only these buses (leg0 .. body)")
    p.add_argument("--direction", choices=("tx", "rx"), help="only frames sent (tx) or received")


def run(args: argparse.Namespace) -> int:
    lines = candump_lines(args.file, args.bus, args.direction)
    if not args.output:
        for line in lines:
            sys.stdout.write(line + "\n")
        return 0
    out = Path(args.output)
    n = 0
    with atomic_output(out, "w") as fh:
        for n, line in enumerate(lines, 1):  # noqa: B007 (n is the count afterwards)
            fh.write(line + "\n")
    print(f"{out}: {n} frames")
    return 0
