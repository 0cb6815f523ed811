"""`wheelleg log layout [-o FILE]`: the Foxglove layout of the main job (print or write it).

In Foxglove: open the log (File > Open local file), then Layouts > Import from file... and pick
the written JSON. It shows the robot in 3D, pitch/roll in degrees, support forces with targets,
strut forces, mode transitions and the log.
"""

from __future__ import annotations

import argparse
import sys

from tools.errors import UsageError
from tools.foxglove.main_layout import LAYOUT_PATH

HELP = "print or write the Foxglove layout of the main job"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", metavar="FILE.json", help="write here (default: stdout)")


def run(args: argparse.Namespace) -> int:
    text = LAYOUT_PATH.read_text()
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        with open(args.output, "x") as fh:
            fh.write(text)
    except FileExistsError:
        raise UsageError(f"-o {args.output}: exists (not overwritten)") from None
    except OSError as e:
        raise UsageError(f"-o {args.output}: cannot write: {e.strerror}") from None
    print(f"layout: {args.output}")
    return 0
