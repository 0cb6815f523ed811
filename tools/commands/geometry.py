"""`wheelleg geometry [--json]`: the leg layout, its strut lengths and conditioning over the test
workspace, and the force-limited minimum time of the 0.15 m X step (tools/geometry_report.py)."""

from __future__ import annotations

import argparse
import math

from firmware.kinematics import inverse_kinematics
from firmware.params import FirmwareParams, load_params
from tools.assembly import route_overrides
from tools.commands._options import add_set_option
from tools.errors import UsageError
from tools.geometry_report import min_step_time, workspace_ranges
from tools.output import print_json

NAME = "geometry"
HELP = "leg joint layout, strut length and Jacobian condition ranges, minimum X-step time"


def finite_float(text: str) -> float:
    """argparse type: a finite real number (so 'abc', 'nan' and 'inf' are usage errors)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: '{text}'") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: '{text}'")
    return v


LEG_SECTIONS = ("firmware", "plant")  # the firmware's model of the leg, the true strut stroke


def add_params_arguments(p: argparse.ArgumentParser) -> None:
    """--params FILE and --set KEY=VALUE, shared by the leg verbs (geometry, ik, fk)."""
    p.add_argument("--params", metavar="FILE", help="firmware parameter file (default: packaged)")
    add_set_option(p, LEG_SECTIONS)


def params_from_args(args: argparse.Namespace) -> FirmwareParams:
    over = route_overrides(args.overrides, verb=args.verb, accepts=LEG_SECTIONS)
    return load_params(args.params, over.firmware)


def robot_from_args(args: argparse.Namespace):
    """The true robot (plant/robot.toml after `plant.` overrides): the strut stroke."""
    from plant.params import load_robot

    over = route_overrides(args.overrides, verb=args.verb, accepts=LEG_SECTIONS)
    return load_robot(None, over.plant)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    add_params_arguments(p)
    p.add_argument("--distance", type=finite_float, default=0.15, metavar="M",
                   help="X step for the minimum-time figure, m (default 0.15)")
    p.add_argument("--force-limit", type=finite_float, default=700.0, metavar="N",
                   help="strut force limit, N (default 700)")
    p.add_argument("--samples", type=int, default=2000, metavar="N",
                   help="random workspace samples on top of the 3^6 grid (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the workspace samples")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    if args.samples < 0:
        raise UsageError(f"--samples must be >= 0 (got {args.samples})")
    params = params_from_args(args)
    g = params.geometry
    lengths, _ = inverse_kinematics(g, g.neutral_pose())
    ws = workspace_ranges(g, n_random=args.samples, seed=args.seed)
    step = min_step_time(g, params.plate, args.distance, args.force_limit)
    print(f"parameters: {params.source}")
    print(f"neutral height {g.neutral_height_m * 1e3:.1f} mm, plate mass {params.plate.mass_kg} kg")
    print(f"{'strut':>5s}  {'base joint a_i in A [mm]':>26s}  {'plate joint b_i in B [mm]':>26s}"
          f"  {'L neutral [mm]':>14s}")
    for i in range(6):
        a, b = g.base_joints[i] * 1e3, g.plate_joints[i] * 1e3
        print(f"{i:5d}  {a[0]:8.2f} {a[1]:8.2f} {a[2]:8.2f}  {b[0]:8.2f} {b[1]:8.2f} {b[2]:8.2f}"
              f"  {lengths[i] * 1e3:14.3f}")
    h = ws["half_ranges"]
    print(f"workspace: x,y +-{h[0]:.2f} m, z neutral +-{h[2]:.2f} m, roll/pitch +-{h[3]:.2f} rad, "
          f"yaw +-{h[5]:.2f} rad ({ws['n_poses']} poses: 3^6 grid + {args.samples} random, "
          f"seed {args.seed})")
    print(f"strut length range: {ws['length_min_m'] * 1e3:.1f} .. {ws['length_max_m'] * 1e3:.1f} mm"
          f" (stroke {ws['stroke_m'] * 1e3:.1f} mm)")
    print(f"J_p condition number: neutral {ws['cond_neutral']:.2f}, workspace "
          f"{ws['cond_min']:.2f} .. {ws['cond_max']:.2f}")
    print(f"minimum time of a {step['distance_m']:.3f} m X step with |f| <= "
          f"{step['force_limit_n']:.0f} N: {step['min_time_s'] * 1e3:.1f} ms "
          f"(10-90 % rise {step['rise_time_10_90_s'] * 1e3:.1f} ms, peak accel "
          f"{step['peak_accel_mps2']:.1f} m/s^2, decel {step['peak_decel_mps2']:.1f} m/s^2, "
          f"peak speed {step['peak_velocity_mps']:.2f} m/s)")
    if args.json:
        print_json({
            "source": params.source,
            "base_joints_mm": (g.base_joints * 1e3).tolist(),
            "plate_joints_mm": (g.plate_joints * 1e3).tolist(),
            "neutral_pose": g.neutral_pose().tolist(),
            "neutral_lengths_m": lengths.tolist(),
            "workspace": ws,
            "min_step": step,
        })
    return 0
