"""`wheelleg dbc [-o FILE]`: write the protocol DBC, the one source of every frame layout."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hal.codec import load_protocol
from tools.atomic_file import atomic_output
from tools.errors import UsageError

NAME = "dbc"
HELP = "write the CAN protocol DBC (one leg bus + the body bus) to stdout or a file"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("-o", "--output", metavar="FILE", help="write to FILE instead of stdout")
    return p


def _write_atomic(path: Path, text: str) -> None:
    if not path.parent.is_dir():
        raise UsageError(f"{path}: folder {path.parent} does not exist")
    with atomic_output(path, "w", error=UsageError) as fh:
        fh.write(text)


def run(args: argparse.Namespace) -> int:
    text = load_protocol().dbc_text  # parsed (and so validated) before anything is written
    if args.output:
        _write_atomic(Path(args.output), text)
        print(f"wrote {args.output} ({len(text.encode())} bytes)", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0
