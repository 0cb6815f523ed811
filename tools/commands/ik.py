"""`wheelleg ik X Y Z ROLL PITCH YAW [--json]`: strut lengths (m) of a pose (m, rad) in frame A."""

from __future__ import annotations

import argparse

from firmware.errors import KinematicsError
from firmware.kinematics import inverse_kinematics
from tools.commands.geometry import (
    add_params_arguments,
    finite_float,
    params_from_args,
    robot_from_args,
)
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
    from tools.reachability import leg_reach

    params = params_from_args(args)
    reach = leg_reach(params, robot_from_args(args))
    pose = [getattr(args, n.lower()) for n in POSE_NAMES]
    lengths, units = inverse_kinematics(params.geometry, pose)
    outside = reach.stroke_problems(lengths)
    if outside:
        raise KinematicsError(f"pose unreachable: {', '.join(outside)} outside {reach.stroke_text}")
    for i, (L, s) in enumerate(zip(lengths, units, strict=True)):
        print(f"L{i + 1} = {L:.9f} m   s = ({s[0]:+.6f}, {s[1]:+.6f}, {s[2]:+.6f})")
    off = reach.workspace_problems(pose)
    print(f"within {reach.stroke_text}; " + (
        "outside the controller's workspace (firmware mpc.y_min/y_max): " + "; ".join(off)
        if off else "within the controller's workspace"))
    if args.json:
        print_json({"pose": pose, "lengths_m": lengths.tolist(), "units": units.tolist(),
                    "in_stroke": True, "in_workspace": not off})
    return 0
