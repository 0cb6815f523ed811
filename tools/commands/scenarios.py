"""`wheelleg scenarios`: the scenarios, one line each."""

from __future__ import annotations

import argparse

from tools.scenarios import DEFAULT_SCENARIO, SCENARIOS

NAME = "scenarios"
HELP = "list the scenarios, one line each"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return sub.add_parser(NAME, help=HELP, description=HELP)


def run(args: argparse.Namespace) -> int:
    for name in sorted(SCENARIOS):
        mark = " (default)" if name == DEFAULT_SCENARIO else ""
        print(f"{name:14s} {SCENARIOS[name].summary}{mark}")
    return 0
