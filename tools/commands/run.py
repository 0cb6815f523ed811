"""`wheelleg run [SCENARIO] ...`: run a scenario on the virtual CAN plant, log it, show metrics.

Exit 1 when the run ended in FAULT or SAFE (final mode and reason on stderr; log and metrics
written all the same), 2 on bad input."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware.modes import Mode
from tools.commands._options import add_duration_option, add_seed_option, add_set_option
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.options import add_log_arguments, log_options
from tools.output import print_json
from tools.scenarios import DEFAULT_SCENARIO, get_scenario

NAME = "run"
HELP = "run a scenario against the virtual CAN plant and write its MCAP log"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"scenario name (default {DEFAULT_SCENARIO}; see `wheelleg scenarios`)",
    )
    p.add_argument("--controller", choices=("mpc", "pi"), default="mpc", help="inner loop")
    add_set_option(p)
    add_duration_option(p, "simulated seconds (default: the scenario's)")
    add_seed_option(p, "seed of every noise source (default 1)")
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


def robot_overrides(args: argparse.Namespace) -> list[str]:
    out = []
    if getattr(args, "impedance", None):
        out.append(f'impedance="{args.impedance}"')
    if getattr(args, "legs", None):
        out.append(f'legs="{args.legs}"')
    if getattr(args, "terrain", None):
        out.append(f'terrain="{args.terrain}"')
    if getattr(args, "speed", None) is not None:
        out.append(f"speed_mps={args.speed!r}")
    return out


def run(args: argparse.Namespace) -> int:
    scen = get_scenario(args.scenario)
    log_opts = log_options(args)
    req = RunRequest(
        scenario=scen.name,
        controller=args.controller,
        overrides=args.overrides,
        duration_s=args.duration,
        seed=args.seed,
        out=args.out,
        progress=True,
        plot=not args.no_plot,
        extra_scenario_options=robot_overrides(args),
        faults=args.faults,
        start_time_ns=log_opts.start_time_ns,
        live_port=log_opts.live_port if log_opts.live else None,
    )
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
