"""`wheelleg run [SCENARIO] ...`: run a scenario on the virtual CAN plant, log it, show metrics.

Exit 1 when the run ended in FAULT or SAFE (final mode and reason on stderr; log and metrics
written all the same), 2 on bad input."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware.modes import Mode
from tools.commands._options import add_run_options, request_from_args
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.options import add_log_arguments, log_options
from tools.output import print_json
from tools.scenarios import get_scenario
from tools.set_text import assignment

NAME = "run"
HELP = "run a scenario against the virtual CAN plant and write its MCAP log"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    add_run_options(p, "simulated seconds (default: the scenario's)")
    p.add_argument(
        "--fault",
        dest="faults",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault: KIND:TARGET@START[+DURATION][,KEY=VALUE] (docs/faults.md)",
    )
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mcap", help="log file")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG of key signals")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_robot_options(p)
    add_log_arguments(p)
    return p


def add_robot_options(p: argparse.ArgumentParser) -> None:
    """The whole-robot options (speed-bumps); each maps onto a scenario.KEY override."""
    g = p.add_argument_group("whole-robot scenarios (speed-bumps)")
    g.add_argument("--impedance", choices=("adaptive", "constant", "off", "rigid"), default=None,
                   help="off: every leg holds its pose; rigid: every leg's struts braked")
    g.add_argument("--legs", choices=("left", "all"), default=None)
    g.add_argument(
        "--terrain", default=None, metavar="FILE", help="terrain CSV (x_m,z_left_m,z_right_m)"
    )
    g.add_argument("--speed", type=float, default=None, metavar="M_S", help="commanded speed, m/s")


ROBOT_FLAGS = {"impedance": "impedance", "legs": "legs", "terrain": "terrain", "speed": "speed_mps"}
"""Whole-robot flag -> the scenario option (scenario.KEY) it sets."""


def robot_overrides(args: argparse.Namespace) -> list[str]:
    """The scenario options the whole-robot flags given stand for."""
    return [assignment(key, getattr(args, flag)) for flag, key in ROBOT_FLAGS.items()
            if getattr(args, flag, None) is not None]


def run(args: argparse.Namespace) -> int:
    scen = get_scenario(args.scenario)
    log_opts = log_options(args)
    live_port = log_opts.live_port if log_opts.live else None
    req = request_from_args(RunRequest, args, scenario=scen.name, duration_s=args.duration,
                            progress=True, plot=not args.no_plot, live_port=live_port,
                            extra_scenario_options=robot_overrides(args),
                            start_time_ns=log_opts.start_time_ns)
    res = run_scenario(req)
    print_summary(scen, res)
    if args.json:
        print_json({"scenario": scen.name, "log": str(res.log_path),
                    "png": str(res.png) if res.png else None, **res.metrics})
    if Mode(res.final_mode).is_terminal or res.final_reason:
        why = f": {res.final_reason}" if res.final_reason else ""
        print(f"wheelleg run: firmware ended in {res.final_mode}{why}", file=sys.stderr)
        return 1  # a mission that faulted or was degraded to braked struts did not complete
    return 0


def print_summary(scen, res) -> None:
    m = res.metrics
    print(f"scenario {scen.name}")
    keys = [k for k in scen.headline if k in m] + [k for k in m if k not in scen.headline]
    for k in keys:
        v = m[k]
        print(f"  {k:32s} {v:.6g}" if isinstance(v, float) else f"  {k:32s} {v}")
    print(f"log: {res.log_path}")
    if res.png is not None:
        print(f"plot: {res.png}")
