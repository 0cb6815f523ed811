"""Options several verbs share, defined once: `--set` (routed by tools/assembly.py), `--duration`,
`--seed`, and the real-time scheduling flags."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from tools.assembly import SECTIONS

_WHERE = {"firmware": "a firmware key", "plant": "plant.KEY", "hal": "hal.KEY",
          "scenario": "scenario.KEY"}


def add_set_option(p: argparse.ArgumentParser, accepts: Sequence[str] = SECTIONS) -> None:
    """`--set KEY=VALUE` (repeatable) into `args.overrides`; the help says what the verb takes."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override " + ", ".join(_WHERE[s] for s in accepts))


def add_duration_option(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--duration", type=float, default=None, metavar="S", help=help)


def add_seed_option(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--seed", type=int, default=1, help=help)


def add_scheduling_options(p: argparse.ArgumentParser, priority: int | None, cpu_help: str
                           ) -> None:
    """`--priority` (SCHED_FIFO, default `priority`; None = normal scheduling) and `--cpu`."""
    default = "no" if priority is None else str(priority)
    p.add_argument("--priority", type=int, default=priority,
                   help=f"SCHED_FIFO priority, where permitted (default {default})")
    p.add_argument("--cpu", type=int, default=None, help=cpu_help)
