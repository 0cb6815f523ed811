"""`wheelleg log SUBVERB ...`: inspect MCAP logs (info, cat, plot, candump, report, compare,
doctor, recover, attachments, metadata, layout, filter, merge, decode). Each sub-verb lives in its
own module of `tools/logtools/`, which exposes `HELP`, `add_arguments(parser)` and
`run(args) -> int`; all of them read through `tools.logtools.reader`, so a bad file gets the
same one-line `LogFileError` everywhere.
"""

from __future__ import annotations

import argparse
import importlib

NAME = "log"
HELP = "inspect MCAP logs: info, cat, plot, candump, report, compare, doctor, recover, ..."
SUBVERBS = (
    "info", "cat", "plot", "candump", "report", "compare", "doctor", "recover",
    "attachments", "metadata", "layout", "filter", "merge", "decode",
)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    verbs = p.add_subparsers(dest="log_verb", metavar="SUBVERB")
    for name in SUBVERBS:
        mod = importlib.import_module(f"tools.logtools.{name}")
        doc = (mod.__doc__ or "").strip()
        sp = verbs.add_parser(
            name, help=mod.HELP, description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(sp)
        sp.set_defaults(log_run=mod.run)
    p.set_defaults(log_parser=p)
    return p


def run(args: argparse.Namespace) -> int:
    handler = getattr(args, "log_run", None)
    if handler is None:
        args.log_parser.print_help()
        return 2
    return int(handler(args) or 0)
