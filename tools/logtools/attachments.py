"""`wheelleg log attachments FILE [--extract NAME ... | --all] [-o DIR]`: list or extract.

Without options: one line per attachment (name, media type, bytes). ``--extract NAME`` writes
that attachment to ``DIR/NAME`` (DIR defaults to the current folder); an existing file is not
overwritten.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.errors import UsageError
from tools.logtools.reader import open_log

HELP = "list the log's attachments (DBC, parameter files) or extract them"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--extract", nargs="+", metavar="NAME", default=[], help="attachments to write")
    p.add_argument("--all", action="store_true", help="extract every attachment")
    p.add_argument("-o", "--output-dir", type=Path, default=Path("."), metavar="DIR")


def run(args: argparse.Namespace) -> int:
    with open_log(args.file) as log:
        atts = {a.name: a for a in log.attachments()}
    if not args.extract and not args.all:
        for a in atts.values():
            print(f"{a.name:28s} {a.media_type:20s} {len(a.data):8d} bytes")
        return 0
    names = list(atts) if args.all else args.extract
    missing = [n for n in names if n not in atts]
    if missing:
        raise UsageError(f"{args.file}: no attachment '{missing[0]}' (have: {', '.join(atts)})")
    targets = [args.output_dir / Path(n).name for n in names]
    exists = [t for t in targets if t.exists()]
    if exists:
        raise UsageError(f"{exists[0]}: exists (not overwritten)")
    args.output_dir.mkdir(parents=True, exist_ok=True)
    for n, t in zip(names, targets, strict=True):
        t.write_bytes(atts[n].data)
        print(f"{t}")
    return 0
