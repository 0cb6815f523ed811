"""`wheelleg log metadata FILE [--name NAME] [--json]`: the log's metadata records.

Plain: one ``name.key = value`` line each; ``--json`` prints ``{name: {key: value}}``.
"""

from __future__ import annotations

import argparse

from tools.errors import UsageError
from tools.logtools.reader import open_log
from tools.output import print_json

HELP = "print the log's metadata records (run: scenario, seed, versions, ...)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("--name", metavar="NAME", help="only this record (e.g. run)")
    p.add_argument("--json", action="store_true", help="one JSON object")


def run(args: argparse.Namespace) -> int:
    with open_log(args.file) as log:
        meta = log.metadata()
    if args.name is not None:
        if args.name not in meta:
            raise UsageError(f"{args.file}: no metadata '{args.name}' (have: {', '.join(meta)})")
        meta = {args.name: meta[args.name]}
    if args.json:
        print_json(meta)
        return 0
    for name, rec in meta.items():
        for k, v in rec.items():
            print(f"{name}.{k} = {v}")
    return 0
