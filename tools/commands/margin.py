"""`wheelleg margin [SCENARIO]`: identify the loop gain at the plant input and print the margins."""

from __future__ import annotations

import argparse

from tools.commands._options import add_run_options
from tools.output import print_json
from tools.scenarios import get_scenario

NAME = "margin"
HELP = ("inject a multisine at the drives' input, identify L = -U/E per leg and wrench direction, "
        "print gain/phase/modulus margins")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    add_run_options(p)
    p.add_argument("--ident", action="append", default=[], metavar="KEY=VALUE",
                   help="override tools/analysis/margin.toml (e.g. periods=3, directions=[\"y\"])")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    from tools.analysis.margin_report import load_config, measure_margins, table_lines
    from tools.assembly import check_seed

    scen = get_scenario(args.scenario)
    check_seed(args.seed)
    cfg = load_config(args.ident)
    res = measure_margins(scen.name, args.overrides, cfg, args.seed, args.controller)
    print(f"scenario {scen.name}  {' '.join(args.overrides)}")
    for line in table_lines(res):
        print(line)
    if args.json:
        print_json(res)
    return 0
