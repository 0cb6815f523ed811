"""`wheelleg faults`: run the fault matrix (tools/faults/matrix.py) and print its table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.commands._options import add_seed_option
from tools.errors import UsageError
from tools.output import print_json

NAME = "faults"
HELP = "run every fault kind on its target (short scenarios) and tabulate the firmware's reaction"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--out", type=Path, default=Path("logs/faults"), metavar="DIR",
                   help="folder of the runs' logs (default logs/faults)")
    p.add_argument("--only", action="append", default=[], metavar="NAME",
                   help="run only rows whose name contains NAME (repeatable)")
    add_seed_option(p, "seed of every run (default 1)")
    p.add_argument("--png", type=Path, default=None, metavar="FILE.png",
                   help="write the matrix figure (default DIR/faults.png)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    from tools.faults.matrix import ROWS, plot_matrix, run_matrix, table_lines

    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0 (got {args.seed})")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: not a folder")
    rows = [r for r in ROWS if not args.only or any(o in r.name for o in args.only)]
    if not rows:
        raise UsageError(f"--only {' '.join(args.only)}: no such row "
                         f"(rows: {', '.join(r.name for r in ROWS)})")

    def progress(r) -> None:
        print(f"  {r.name}: {'ok' if r.passed else 'RED'}", file=sys.stderr, flush=True)

    results = run_matrix(args.out, rows, args.seed, progress)
    for line in table_lines(results):
        print(line)
    png = plot_matrix(results, args.png or args.out / "faults.png")
    print(f"plot: {png}")
    red = [r.name for r in results if not r.passed]
    print(f"{len(results) - len(red)}/{len(results)} rows meet their expectation"
          + (f"; red: {', '.join(red)}" if red else ""))
    if args.json:
        print_json({"rows": [r.as_dict() for r in results], "png": str(png), "red": red})
    return 0
