"""`wheelleg ik X Y Z ROLL PITCH YAW [--json]`: strut lengths (m) of a pose (m, rad) in frame A."""

from __future__ import annotations

import argparse

from firmware.kinematics import inverse_kinematics
from tools.commands.geometry import add_params_arguments, finite_float, params_from_args
from tools.output import print_json

NAME = "ik"
HELP = "inverse kinematics: pose (m, rad) -> six strut lengths (m)"
POSE_NAMES = ("X", "Y", "Z", "ROLL", "PITCH", "YAW")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP + " (leading '--' before negatives "
                       "in exponent form, e.g. -- 0 0 -1e0 0 0 0)")
    for name in POSE_NAMES:
        p.add_argument(name.lower(), type=finite_float, metavar=name)
    add_params_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    geom = params_from_args(args).geometry
    pose = [getattr(args, n.lower()) for n in POSE_NAMES]
    lengths, units = inverse_kinematics(geom, pose)
    for i, (L, s) in enumerate(zip(lengths, units, strict=True)):
        print(f"L{i + 1} = {L:.9f} m   s = ({s[0]:+.6f}, {s[1]:+.6f}, {s[2]:+.6f})")
    if args.json:
        print_json({"pose": pose, "lengths_m": lengths.tolist(), "units": units.tolist()})
    return 0
