"""Options several verbs share, defined once: the scenario, `--controller`, `--set` (routed by
tools/assembly.py), `--duration`, `--seed`, the real-time scheduling flags; and the one way a
verb's parsed options become its typed request (`request_from_args`)."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any, TypeVar

from tools.assembly import CONTROLLERS, SECTIONS
from tools.scenarios import DEFAULT_SCENARIO

T = TypeVar("T")
DEFAULT_CONTROLLER = "mpc"
_WHERE = {"firmware": "a firmware key", "plant": "plant.KEY", "hal": "hal.KEY",
          "scenario": "scenario.KEY"}


def add_scenario_argument(p: argparse.ArgumentParser) -> None:
    """The optional positional SCENARIO (default: the default scenario)."""
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                   help=f"scenario name (default {DEFAULT_SCENARIO}; see `wheelleg scenarios`)")


def add_controller_option(p: argparse.ArgumentParser) -> None:
    """`--controller` (the inner loop)."""
    p.add_argument("--controller", choices=CONTROLLERS, default=DEFAULT_CONTROLLER,
                   help="inner loop")


def add_run_options(p: argparse.ArgumentParser, duration_help: str | None = None) -> None:
    """What selects a lockstep run: SCENARIO, `--controller`, `--set`, [`--duration`], `--seed`."""
    add_scenario_argument(p)
    add_controller_option(p)
    add_set_option(p)
    if duration_help is not None:
        add_duration_option(p, duration_help)
    add_seed_option(p, "seed of every noise source (default 1)")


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


def request_from_args(cls: type[T], args: argparse.Namespace, **given: Any) -> T:
    """A verb's typed request (dataclass `cls`) from its parsed options: every field takes the
    option of the same name, `given` sets (or replaces) the rest; a field neither names keeps
    its default. A name in `given` that `cls` lacks is a TypeError (no silent typo)."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    taken = {k: v for k, v in vars(args).items() if k in names}
    return cls(**{**taken, **given})
