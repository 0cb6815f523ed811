"""`wheelleg fk L1 ... L6 [--guess X Y Z ROLL PITCH YAW] [--json]`: Newton-Raphson forward
kinematics (firmware.kinematics.forward_kinematics) from six strut lengths (m)."""

from __future__ import annotations

import argparse

import numpy as np

from firmware.errors import KinematicsError
from firmware.kinematics import FkStatus, forward_kinematics
from tools.commands.geometry import (
    add_params_arguments,
    finite_float,
    params_from_args,
    robot_from_args,
)
from tools.output import print_json

NAME = "fk"
HELP = "forward kinematics: six strut lengths (m) -> pose (m, rad)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("lengths", type=finite_float, nargs=6, metavar="L", help="strut lengths, m")
    p.add_argument("--guess", type=finite_float, nargs=6, metavar=("X", "Y", "Z", "R", "P", "W"),
                   help="warm start pose, m and rad (default: the neutral pose)")
    p.add_argument("--max-iter", type=int, default=30, help="Newton iterations (default 30)")
    add_params_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    from tools.reachability import leg_reach

    params = params_from_args(args)
    geom = params.geometry
    reach = leg_reach(params, robot_from_args(args))
    outside = reach.stroke_problems(args.lengths)
    if outside:
        raise KinematicsError(f"lengths unreachable: {', '.join(outside)} outside "
                              f"{reach.stroke_text}")
    guess = geom.neutral_pose() if args.guess is None else np.array(args.guess)
    res = forward_kinematics(geom, np.array(args.lengths), guess, max_iter=max(args.max_iter, 0))
    if res.status is FkStatus.NOT_CONVERGED:
        raise KinematicsError(
            f"forward kinematics did not converge in {res.iterations} iterations "
            f"(residual {res.residual_m:.3g} m): lengths unreachable or guess too far"
        )
    if res.status is FkStatus.SINGULAR:
        raise KinematicsError(
            f"forward kinematics hit a singular configuration (condition number {res.cond:.3g})"
        )
    q = res.pose + 0.0  # no '-0.000' in the printout
    off = reach.workspace_problems(q)
    if off:  # a far-off root of the equations (e.g. the mirrored assembly), not the leg's pose
        raise KinematicsError("forward kinematics converged outside the controller's workspace "
                              f"(firmware mpc.y_min/y_max): {'; '.join(off)}")
    print(f"x = {q[0]:+.9f} m  y = {q[1]:+.9f} m  z = {q[2]:+.9f} m")
    print(f"roll = {q[3]:+.9f} rad  pitch = {q[4]:+.9f} rad  yaw = {q[5]:+.9f} rad")
    print(f"{res.iterations} iterations, residual {res.residual_m:.2e} m, cond {res.cond:.3g}")
    if args.json:
        print_json({"pose": q.tolist(), "iterations": res.iterations,
                    "residual_m": res.residual_m, "cond": res.cond, "status": res.status.value})
    return 0
