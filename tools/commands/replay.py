"""`wheelleg replay LOG [--set KEY=VALUE ...]`: feed a log's received frames to the firmware, open
loop, and compare what it sends with the log (tools/replay.py). Exit 0 identical, 1 diverging
(as `diff`), 2 bad input."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.commands._options import add_set_option
from tools.output import print_json

NAME = "replay"
HELP = "replay a log's received frames into the firmware (open loop) and compare its commands"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("log", type=Path, help="an MCAP log of `wheelleg run` or `wheelleg deploy`")
    add_set_option(p, accepts=("firmware", "hal", "scenario"))  # the firmware's side of the run
    p.add_argument("--top", type=int, default=8, metavar="N",
                   help="command signals listed by size of change (default 8)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    from tools.logtools.reader import check_file
    from tools.replay import replay

    check_file(args.log)
    res = replay(args.log, args.overrides)
    d = res.divergence
    if d is None:
        print(f"identical: {res.ticks} ticks, {res.frames_compared} firmware frames")
    else:
        print(f"first divergence at tick {d.tick}: bus {d.bus}, id 0x{d.can_id:03X}, "
              f"logged {d.logged or '(none)'}, replayed {d.replayed or '(none)'}")
    big = sorted(res.changes.items(), key=lambda kv: -kv[1])
    if d is not None:
        print(f"change per command signal over {res.ticks} ticks (max |delta|), "
              f"drive mode differs in {res.mode_changes} commands:")
        for name, v in big[: max(args.top, 0)]:
            print(f"  {name:28s} {v:10.2f} N")
    if args.json:
        print_json({
            "identical": res.identical, "ticks": res.ticks, "frames": res.frames_compared,
            "divergence": None if d is None else {
                "tick": d.tick, "bus": d.bus, "id": d.can_id, "logged": d.logged,
                "replayed": d.replayed},
            "max_change": dict(big), "mode_changes": res.mode_changes,
        })
    return 0 if d is None else 1
