"""`wheelleg reproduce [--quick] [--json] [-o DIR]`: every paper scenario, a table, figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.output import print_json
from tools.reproduce import reproduce

NAME = "reproduce"
HELP = "run every scenario the paper reports; print paper vs ours; write Figs. 4-12 as PNG"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--quick", action="store_true", help="shorter runs (a few minutes on 2 cores)")
    p.add_argument(
        "-o",
        "--output-dir",
        type=Path,
        default=Path("logs/reproduce"),
        metavar="DIR",
        help="logs and figures (default logs/reproduce)",
    )
    p.add_argument("--workers", type=int, default=None, help="parallel runs (default: cores)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def _fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def run(args: argparse.Namespace) -> int:
    rep = reproduce(
        args.output_dir,
        args.quick,
        args.workers,
        progress=lambda k: print(f"  done: {k}", file=sys.stderr, flush=True),
    )
    w = max(len(r["figure"]) for r in rep.table)
    q = max(len(r["quantity"]) for r in rep.table)
    print(f"{'figure':{w}s}  {'quantity':{q}s}  {'unit':4s}  {'paper':>9s}  {'ours':>9s}  as good")
    for r in rep.table:
        print(
            f"{r['figure']:{w}s}  {r['quantity']:{q}s}  {r['unit']:4s}  {_fmt(r['paper']):>9s}  "
            f"{_fmt(r['ours']):>9s}  {r['at_least_as_good']}"
            + (f"  ({r['note']})" if r["note"] else "")
        )
    good = sum(r["at_least_as_good"] == "yes" for r in rep.table)
    judged = sum(r["at_least_as_good"] in ("yes", "no") for r in rep.table)
    print(f"{good} of {judged} judged figures at least as good as the paper")
    for f in rep.figures:
        print(f"figure: {f}")
    if args.json:
        print_json({"table": rep.table, "figures": rep.figures, "logs": rep.logs})
    return 0
