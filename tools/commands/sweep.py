"""`wheelleg sweep SPEC.toml` runs a sweep on Dask; `wheelleg sweep report RESULTS` plots it."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.errors import UsageError
from tools.output import print_json

NAME = "sweep"
HELP = "run a sweep / Monte Carlo of runs on Dask (SPEC.toml), or `sweep report RESULTS`"

DESCRIPTION = """\
wheelleg sweep SPEC.toml [--out R.parquet] [--resume] [--csv] [--keep-logs DIR] [--points 0-3]
                         [--seed N] [--scheduler ADDRESS | --workers N]
wheelleg sweep report RESULTS.parquet [-o DIR] [--pass "METRIC < X" ...] [--min-pass F]

Exit status: sweep 0 when every point finished, 1 when some failed (recorded in the table);
report 0 when the pass fraction reaches --min-pass, 1 when not; 2 for bad input."""


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME, help=HELP, description=DESCRIPTION, formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("target", metavar="SPEC.toml|report", help="a sweep file, or the word report")
    p.add_argument("results", nargs="?", metavar="RESULTS", help="(report) the results table")
    g = p.add_argument_group("running a sweep")
    g.add_argument("--out", type=Path, default=None, metavar="FILE.parquet",
                   help="results table (default logs/sweeps/NAME.parquet)")
    g.add_argument("--resume", action="store_true", help="skip the points already in --out")
    g.add_argument("--csv", action="store_true", help="also write the table as CSV")
    g.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                   help="keep every point's MCAP log in DIR (off: logs are deleted)")
    g.add_argument("--points", default=None, metavar="LIST",
                   help="run only these points of the plan, e.g. 0-3,17 (resumable)")
    g.add_argument("--seed", type=int, default=None, metavar="N",
                   help="the sweep's own seed instead of the file's (new random draws and run "
                        "seeds of the same plan)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (default: a LocalCluster, one worker per core)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster size (default: cores)")
    r = p.add_argument_group("report")
    r.add_argument("-o", "--output-dir", type=Path, default=None, metavar="DIR",
                   help="PNGs and report.md (default: RESULTS without suffix + _report)")
    r.add_argument("--pass", dest="criteria", action="append", default=None, metavar="EXPR",
                   help='criterion "METRIC OP NUMBER" (repeatable; default: the spec\'s)')
    r.add_argument("--min-pass", type=float, default=1.0, metavar="F",
                   help="pass fraction needed for exit status 0 (default 1.0)")
    r.add_argument("--metric", dest="metrics", action="append", default=None, metavar="NAME",
                   help="plot only these metrics (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    if args.target == "report":
        return _report(args)
    if args.results is not None:
        raise UsageError(f"unexpected argument '{args.results}' (a sweep takes one SPEC.toml)")
    from tools.commands._options import request_from_args
    from tools.sweep.execute import SweepOptions, run_sweep
    from tools.sweep.summary import format_summary

    res = run_sweep(args.target, request_from_args(SweepOptions, args, progress=True))
    n, failed = len(res.rows), res.failed
    print(
        f"sweep {res.spec.name}: {n} of {len(res.points)} points in the table ({res.ran} run "
        f"now), {n - len(failed)} finished, {len(failed)} failed"
    )
    for r in failed[:10]:
        print(f"  failed point {r['point']}: {r['error']}")
    sums = res.summary()
    for line in format_summary(sums):
        print(line)
    if res.criteria:
        crit = " and ".join(map(str, res.criteria))
        print(f"pass ({crit}): {res.pass_fraction():.1%} of {n} points")
    print(f"table: {res.table}" + (f" (+ {res.table.with_suffix('.csv')})" if args.csv else ""))
    if args.json:
        print_json(res.as_json(sums))
    return 1 if failed else 0


def _report(args: argparse.Namespace) -> int:
    if args.results is None:
        raise UsageError("sweep report: give the results table (RESULTS.parquet)")
    if not 0.0 <= args.min_pass <= 1.0:
        raise UsageError(f"--min-pass must be within 0..1 (got {args.min_pass})")
    from tools.sweep.sweep_report import write_report

    rep = write_report(
        Path(args.results), args.output_dir, criteria=args.criteria, metrics=args.metrics
    )
    print(f"report: {rep.page}")
    for png in rep.pngs:
        print(f"plot: {png}")
    ok = rep.ok(args.min_pass)
    if rep.criteria:
        print(
            f"pass ({' and '.join(rep.criteria)}): {rep.passed} of {rep.n} points "
            f"= {rep.pass_fraction:.1%} (needed {args.min_pass:.1%}): {'PASS' if ok else 'FAIL'}"
        )
    if args.json:
        print_json(rep.as_json())
    return 0 if ok else 1
