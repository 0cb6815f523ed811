"""`wheelleg deploy`: run the firmware in real time on python-can buses (the robot, or plant-serve).

Buses: `--bus NAME=SPEC[,KEY=VALUE...]`, else python-can's own configuration (`--can-config
FILE`, its default files, the environment); see tools/bus_config.py and docs/deploy.md.

Exit status: 0 mission complete and safe state confirmed; 128+N stopped by signal N (safe state
confirmed); 1 a fault, a bus error, or the safe state not confirmed; 2 bad configuration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.commands._options import (
    add_controller_option,
    add_duration_option,
    add_scheduling_options,
    add_set_option,
)
from tools.errors import UsageError
from tools.logtools.options import add_log_arguments, log_options
from tools.output import print_json

NAME = "deploy"
HELP = "run the firmware in real time on CAN buses (robot, or `wheelleg plant-serve`)"
DEFAULT_MISSION = "hold"
DEPLOY_SECTIONS = ("firmware", "hal", "scenario")  # no plant: it is the robot, or plant-serve's


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--scenario", default=DEFAULT_MISSION,
                   help="mission: hold (default), leg-bezier, leg-attitude")
    add_controller_option(p)
    p.add_argument("--bus", dest="buses", action="append", default=[], metavar="NAME=SPEC",
                   help="a bus: leg0=socketcan:can0, leg0=kvaser:0:1000000,serial=123, "
                        "leg0=socketcand:127.0.0.1:29536, ...")
    p.add_argument("--can-config", type=Path, default=None, metavar="FILE",
                   help="python-can config file, one section per bus name ([default] shared)")
    add_set_option(p, DEPLOY_SECTIONS)
    add_duration_option(p, "mission length in s from boot (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mcap",
                   help="log file (default logs/deploy-SCENARIO.mcap)")
    p.add_argument("--dry-run", action="store_true",
                   help="validate, open and close the buses, send nothing")
    add_scheduling_options(p, 50, "CPU to pin to (default: the highest)")
    p.add_argument("--no-rt", action="store_true", help="neither SCHED_FIFO nor CPU pinning")
    p.add_argument("--safe-cycles", type=int, default=5, metavar="N",
                   help="cycles of confirmed safe state before exiting (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_log_arguments(p, start_time=False)  # deploy logs are stamped with wall-clock time
    return p


def run(args: argparse.Namespace) -> int:
    from tools.assembly import check_writable, plan_run, route_overrides
    from tools.bus_config import bus_specs
    from tools.deployment import DeployOptions, deploy
    from tools.scenarios import SCENARIOS

    if args.safe_cycles < 1:
        raise UsageError("--safe-cycles must be at least 1")
    over = route_overrides(args.overrides, verb="deploy", accepts=DEPLOY_SECTIONS)
    plan = plan_run(args.scenario, args.controller, over, args.duration)
    if not plan.scenario.deployable:
        raise UsageError(
            f"scenario '{plan.name}' ({plan.setup.plant}, {plan.profile.name} profile) is not "
            f"deployable yet: deploy runs single-leg hardware-profile (3 ms) missions: "
            + ", ".join(n for n in sorted(SCENARIOS) if SCENARIOS[n].deployable))
    specs = bus_specs(args.buses, args.can_config, plan.buses)
    out = args.out if args.out is not None else Path("logs") / f"deploy-{plan.name}.mcap"
    if not args.dry_run:
        check_writable(out)
    log_opts = log_options(args)
    opts = DeployOptions(out=out, dry_run=args.dry_run, safe_cycles=args.safe_cycles,
                         priority=None if args.no_rt else args.priority, cpu=args.cpu,
                         live_port=log_opts.live_port if log_opts.live else None)
    outcome, summary = deploy(plan, specs, opts, _say)
    if outcome is not None:
        _report(outcome, summary)
    if args.json:
        print_json(summary)
    return 0 if outcome is None else outcome.exit_status


def _say(line: str) -> None:
    print(line, flush=True)


def _report(outcome, f: dict) -> None:
    legs = [n for n in f["buses"] if n.startswith("leg")]
    safe = (f"safe state (BRAKE) confirmed on {', '.join(legs)}" if outcome.safe_confirmed
            else "safe state NOT confirmed on " + ", ".join(
                f"{n} ({f['buses'][n]['first_error'] or 'safe state not reached'})" for n in legs))
    _say(f"deploy: stopped ({outcome.kind}): {outcome.reason}; final mode {f['final_mode']}; "
         f"{safe}; {f['cycles']} cycles, lateness p50 {f['lateness_p50_us']:.1f} µs "
         f"p99 {f['lateness_p99_us']:.1f} µs max {f['lateness_max_us']:.0f} µs, overruns "
         f"{f['overruns']} (skipped {f['skipped_cycles']}), compute p50 "
         f"{f['compute_p50_us']:.0f} µs p99 {f['compute_p99_us']:.0f} µs; log {f['log']}")
    if outcome.exit_status != 0:
        print(f"wheelleg deploy: {outcome.kind}: {outcome.reason}", file=sys.stderr, flush=True)
