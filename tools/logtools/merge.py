"""`wheelleg log merge IN IN ... -o OUT`: several logs in one, messages in log-time order.

Channels with the same topic and schema become one (a topic with two different schemas is
refused); every input's metadata and attachments are kept (an attachment name given twice is
kept once, from the first input). Messages come out in log-time order (ties: input order, then
file order). A file's messages are only ordered per channel, so the merge sorts them in memory:
it needs about the inputs' uncompressed size of RAM.
"""

from __future__ import annotations

import argparse
import itertools
from contextlib import ExitStack

from tools.errors import UsageError
from tools.logtools.reader import open_log
from tools.logtools.rewrite import LogWriter

HELP = "merge logs into one, in log-time order"


def merge_logs(inputs, out) -> int:
    if len(inputs) < 2:
        raise UsageError("merge needs at least two input logs")
    with ExitStack() as stack:
        logs = [stack.enter_context(open_log(p)) for p in inputs]
        with LogWriter(out, [lg.path for lg in logs]) as w:
            seen: set[str] = set()
            for lg in logs:
                for name, rec in lg.metadata().items():
                    w.add_metadata(name, rec)
                for a in lg.attachments():
                    if a.name not in seen:
                        seen.add(a.name)
                        w.add_attachment(a.name, a.media_type, a.data)
            maps = [{cid: w.channel_of(lg, cid) for cid in lg.channels} for lg in logs]
            streams = [_stream(k, lg, m) for k, (lg, m) in enumerate(zip(logs, maps, strict=True))]
            for t, _, _, cid, data in sorted(itertools.chain(*streams)):
                w.message(cid, t, data)
            return w.messages


def _stream(k: int, log, out_ids: dict[int, int]):
    """(log_time, input, position, output channel, data): the sort key comes first."""
    for i, (ch, t, _, data) in enumerate(log.messages()):
        yield t, k, i, out_ids[ch.id], data


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="IN", help="MCAP logs")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="new log (must not exist)")


def run(args: argparse.Namespace) -> int:
    n = merge_logs(args.files, args.output)
    print(f"{args.output}: {n} messages from {len(args.files)} logs")
    return 0
