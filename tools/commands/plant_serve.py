"""`wheelleg plant-serve`: the plant in real time, its buses served on 127.0.0.1 (socketcand).

Prints the bus → address mapping (the `--bus` values for `wheelleg deploy`) on start, serves until
SIGINT/SIGTERM or `--duration`, then prints the drive modes it last received. See docs/deploy.md.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path

from tools.commands._options import (
    add_duration_option,
    add_scheduling_options,
    add_seed_option,
    add_set_option,
)
from tools.drive_monitor import mode_name
from tools.output import print_json

NAME = "plant-serve"
HELP = "run the plant in real time and serve its CAN buses on 127.0.0.1 (socketcand protocol)"
SERVE_SECTIONS = ("plant", "hal")  # no firmware: deploy runs it

def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--plant", choices=("rig", "robot"), default="rig",
                   help="single-leg rig (default) or the whole robot on flat ground")
    p.add_argument("--host", default="127.0.0.1", help="bind address: 127.0.0.1 only (default)")
    p.add_argument("--port", type=int, default=29536,
                   help="TCP port (0 = any free port; default 29536)")
    add_seed_option(p, "seed of the sensor noise (default 1)")
    add_set_option(p, SERVE_SECTIONS)
    add_duration_option(p, "stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--status", type=Path, default=None, metavar="FILE.json",
                   help="write the server's status (clients, frames, last drive modes) here, 10 Hz")
    add_scheduling_options(p, None, "pin the server to this CPU (keep it off deploy's CPU)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def _build(args: argparse.Namespace):
    from hal.codec import load_protocol
    from hal.hal_config import load_hal_config
    from plant.devices import PlantGateway
    from plant.params import load_robot
    from plant.robot import make_rig, make_robot
    from plant.terrain import load_terrain
    from tools.assembly import check_duration, check_seed, check_substep, route_overrides
    from tools.errors import UsageError
    from tools.plant_server import PlantServer, load_kernels
    from tools.profiles import load_profile, profile_names
    from tools.socketcand_server import check_loopback

    check_loopback(args.host)
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: not a TCP port")
    if args.duration is not None:
        check_duration(args.duration)
    check_seed(args.seed)
    over = route_overrides(args.overrides, verb="plant-serve", accepts=SERVE_SECTIONS)
    params = load_robot(None, over.plant)
    for name in profile_names():  # a client may run at any profile's period
        check_substep(params, load_profile(name))
    hal_cfg = load_hal_config(None, over.hal)
    protocol = load_protocol()
    def make():
        return (make_rig(params, args.seed) if args.plant == "rig"
                else make_robot(params, load_terrain("flat"), args.seed))

    load_kernels(make())
    plant = make()
    return PlantServer(
        plant, protocol, lambda buses: PlantGateway(plant, buses, protocol, hal_cfg),
        host=args.host, port=args.port, status_path=args.status, label=args.plant,
    )


def run(args: argparse.Namespace) -> int:
    server = _build(args)
    stop: list[str] = []

    def on_signal(signum, frame) -> None:
        stop.append(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if args.cpu is not None or args.priority is not None:
            from tools.realtime_sched import RtScheduling

            # the process ends with the server: nothing to restore
            for note in RtScheduling(args.priority, args.cpu).__enter__().notes:
                print(f"plant-serve: {note}", flush=True)
        print(f"plant-serve: {server.label} ({server.plant.n_legs} leg"
              f"{'s' if server.plant.n_legs > 1 else ''}) serving on {server.server.address()} "
              f"(socketcand protocol, loopback only)", flush=True)
        for bus, spec in server.mapping().items():
            print(f"  {bus:5s} --bus {bus}={spec}", flush=True)
        buses = " ".join(f"--bus {b}={s}" for b, s in server.mapping().items())
        print(f"plant-serve: ready: wheelleg deploy {buses}", flush=True)
        duration = None if args.duration is None else round(args.duration * 1e9)
        reason = server.run(duration, lambda: stop[0] if stop else None)
        server.write_status()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        server.close()
    st = server.status()
    modes = "; ".join(
        f"{b} last modes {','.join(mode_name(m) for m in d['last_modes'])} "
        f"({d['brake_frames_since_force']} BRAKE frames since the last FORCE)"
        for b, d in st["drives"].items()
    )
    print(f"plant-serve: stopped ({reason}) at t={st['t_s']:.3f} s, plant lag max "
          f"{st['lag_max_ms']:.2f} ms, {st['slips']} time-base slips ({st['slipped_s']:.3f} s); "
          f"{modes}", flush=True)
    if args.json:
        print_json(st)
    return 0
