"""`wheelleg bench [GROUP ...] [--quick] [--json]`: run the benchmark groups and print medians."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

from tools import benchmarks
from tools.errors import UsageError
from tools.output import print_json

NAME = "bench"
HELP = "run benchmarks (median/p99 µs) for kinematics, plant, can, mpc, log, cycle, startup, ..."


def _groups() -> dict[str, object]:
    out = {}
    for info in pkgutil.iter_modules(benchmarks.__path__):
        if info.name.startswith("_") or info.name == "timing":
            continue
        mod = importlib.import_module(f"tools.benchmarks.{info.name}")
        out[mod.NAME] = mod
    return dict(sorted(out.items()))


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("groups", nargs="*", metavar="GROUP", help="groups to run (default: all)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--list", action="store_true", help="list the groups and exit")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    groups = _groups()
    if args.list:
        for name, mod in groups.items():
            print(f"{name:12s} {mod.HELP}")
        return 0
    names = args.groups or list(groups)
    unknown = [n for n in names if n not in groups]
    if unknown:
        raise UsageError(f"unknown benchmark group '{unknown[0]}' (known: {', '.join(groups)})")
    results: dict[str, dict] = {}
    for name in names:
        res = groups[name].run(quick=args.quick)
        results[name] = res
        print(f"== {name}")
        for case, fig in res.items():
            if isinstance(fig, dict) and "median_us" in fig:
                extra = "  ".join(
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in fig.items()
                    if k not in ("median_us", "p99_us", "min_us", "max_us", "n")
                )
                print(
                    f"  {case:40s} median {fig['median_us']:9.2f} µs"
                    f"   p99 {fig['p99_us']:9.2f} µs  {extra}"
                )
            else:
                print(f"  {case:40s} {fig}")
    if args.json:
        print_json(results)
    return 0
