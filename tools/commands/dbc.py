"""`wheelleg dbc [-o FILE]`: write the protocol DBC, the one source of every frame layout."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from hal.codec import load_protocol
from tools.errors import UsageError

NAME = "dbc"
HELP = "write the CAN protocol DBC (one leg bus + the body bus) to stdout or a file"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("-o", "--output", metavar="FILE", help="write to FILE instead of stdout")
    return p


def _write_atomic(path: Path, text: str) -> None:
    # a temporary file in the same folder, renamed over the target: never a half-written DBC
    if not path.parent.is_dir():
        raise UsageError(f"{path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise UsageError(f"{path}: cannot write: {e.strerror or e}") from None


def run(args: argparse.Namespace) -> int:
    text = load_protocol().dbc_text  # parsed (and so validated) before anything is written
    if args.output:
        _write_atomic(Path(args.output), text)
        print(f"wrote {args.output} ({len(text.encode())} bytes)", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0
