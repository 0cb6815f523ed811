"""The `wheelleg` command line.

Each verb is one module in `tools/commands/` exposing `NAME`, `HELP`, `add_parser(sub)` and
`run(args) -> int`; verbs are discovered from that folder, so adding a verb touches nothing else.
Any `WheellegError` (bad input, failed check) becomes one line on stderr and exit status 2;
a Python traceback never reaches the user for an input mistake.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

from hal.errors import WheellegError
from tools import commands
from tools.run_metadata import package_version


class _OneLineParser(argparse.ArgumentParser):
    """argparse's usage mistakes as one line and exit 2, like every other bad input."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog="wheelleg",
        description="Firmware-in-the-loop simulator for a Stewart-platform wheel-legged robot.",
    )
    version = f"wheelleg {package_version('wheelleg')}"
    parser.add_argument("--version", action="version", version=version)
    sub = parser.add_subparsers(dest="verb", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        try:
            module = importlib.import_module(f"tools.commands.{info.name}")
        except ImportError as e:  # a verb whose dependency is missing disables only itself
            p = sub.add_parser(info.name, help=f"(unavailable: {e})")
            p.set_defaults(verb_run=_unavailable(info.name, e))
            continue
        p = module.add_parser(sub)
        p.set_defaults(verb_run=module.run)
    return parser


def _unavailable(name: str, err: Exception):
    def run(args: argparse.Namespace) -> int:
        print(f"wheelleg {name}: unavailable: {err}", file=sys.stderr)
        return 2

    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "verb_run", None):
        parser.print_help()
        return 2
    try:
        return int(args.verb_run(args) or 0)
    except WheellegError as e:
        print(f"wheelleg {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"wheelleg {args.verb}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `wheelleg log cat ... | head`
        return 0


if __name__ == "__main__":
    sys.exit(main())
