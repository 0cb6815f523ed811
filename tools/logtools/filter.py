"""`wheelleg log filter IN -o OUT [--include T ...] [--exclude T ...] [--start T] [--end T]`.

Copies the selected messages, with their channels, the metadata and the attachments, into a new
log. Topics: names, globs (``/fw/leg*/control``, ``/can/*``) or ``re:REGEX``; ``--exclude`` wins
over ``--include``. Times: seconds from the log start, epoch ns or RFC 3339; ``--end`` exclusive.
"""

from __future__ import annotations

import argparse

from tools.errors import UsageError
from tools.logtools.cat import time_window
from tools.logtools.reader import open_log
from tools.logtools.rewrite import LogWriter
from tools.logtools.topicsel import select

HELP = "copy a log keeping only some topics and a time range"


def filter_log(src, out, include=None, exclude=(), start=None, end=None) -> int:
    """Write the selected part of `src` to `out`; returns the number of messages written."""
    with open_log(src) as log:
        topics = select(log.topics(), include, exclude, str(src))
        if not topics:
            raise UsageError(f"{src}: the patterns leave no topic")
        lo, hi = time_window(log, start, end)
        with LogWriter(out, [log.path]) as w:
            w.copy_extras(log)
            ids: dict[int, int] = {}
            for ch, t, _, data in log.messages(topics, lo, hi):
                cid = ids.get(ch.id)
                if cid is None:
                    cid = ids[ch.id] = w.channel_of(log, ch.id)
                w.message(cid, t, data)
            return w.messages


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="IN", help="MCAP log")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="new log (must not exist)")
    p.add_argument("--include", "-y", nargs="+", metavar="T", help="topics to keep (default all)")
    p.add_argument("--exclude", "-n", nargs="+", metavar="T", default=[], help="topics to drop")
    p.add_argument("--start", metavar="T", help="from T (s from start, epoch ns, RFC 3339)")
    p.add_argument("--end", metavar="T", help="up to (excluding) T")


def run(args: argparse.Namespace) -> int:
    n = filter_log(args.file, args.output, args.include, args.exclude, args.start, args.end)
    print(f"{args.output}: {n} messages")
    return 0
