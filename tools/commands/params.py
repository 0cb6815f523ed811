"""`wheelleg params [--json] [--set KEY=VALUE ...]`: every firmware parameter, value, unit."""

from __future__ import annotations

import argparse

from firmware.params import load_params
from tools.assembly import route_overrides
from tools.commands._options import add_set_option
from tools.output import print_json

NAME = "params"
HELP = "list every firmware parameter key with its value and unit"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    add_set_option(p, ("firmware",))
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    over = route_overrides(args.overrides, verb="params", accepts=("firmware",))
    params = load_params(None, over.firmware)
    rows = [(r.key, r.value, r.unit) for r in params.records]
    width = max(len(k) for k, _, _ in rows)
    for key, value, unit in rows:
        print(f"{key:{width}s}  {value!s:24s} {unit}")
    if args.json:
        print_json({key: {"value": value, "unit": unit} for key, value, unit in rows})
    return 0
