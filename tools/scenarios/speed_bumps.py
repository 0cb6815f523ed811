"""`speed-bumps`: the whole robot rolls over the paper's two speed bumps (Sec. 5.2, Figs. 9-12).

Set-up: the robot stands on flat ground on braked struts; at `enable_at_s` the firmware goes
ACTIVE, every leg holding its neutral pose, and each force-tracking leg takes its measured support
force as its target (the paper's 605 N / 640 N were measured the same way); at `drive_start_s`
the wheel drives ramp to `speed_mps` and the robot rolls over the terrain (default: the built-in
bumps under the left wheels).

Options: `impedance` adaptive | constant | off (off: every leg holds its pose rigidly — the
passive baseline), `legs` left (LF, LH force-tracking, the right legs holding pose: the paper's
experiment) | all, `terrain` (built-in name or a CSV path), `speed_mps`.

Metrics come from the plant's ground truth (and, separately, the IMU attitude the firmware saw):
body pitch/roll min, max and peak-to-peak (deg) over the rolling phase; per force-tracking leg the
support-force error RMS and max (N and % of its target); each leg's Z elongation on each bump
(cm, from its level before the bump; the signed extreme, negative = retracted); the time each
bump took (the front wheel's first contact to the hind wheel's last, as the paper counts it); the
body's vertical acceleration RMS.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from firmware.app import LegMission
from firmware.references import Hold
from hal.config import Table
from plant.errors import TerrainError
from plant.terrain import load_terrain
from tools.logtools.series import LogSeries
from tools.scenarios.base import Scenario, Setup

TRUTH = "/plant/truth"
IMU = "/fw/imu"
LEG_NAMES = ("LF", "LH", "RF", "RH")
LEFT, RIGHT = (0, 1), (2, 3)
TOPICS = (TRUTH, IMU, *(f"/fw/leg{i}/control" for i in range(4)))


def _build(t: Table, ctx: dict[str, Any]) -> Setup:
    t.str("summary")
    profile = t.str("profile", choices=("hardware", "paper-sim"))
    duration = t.float("duration_s", "s", positive=True)
    enable = t.float("enable_at_s", "s", nonneg=True)
    drive_start = t.float("drive_start_s", "s", nonneg=True)
    speed = t.float("speed_mps", "m/s", positive=True, max=3.0)
    impedance = t.str("impedance", choices=("adaptive", "constant", "off"))
    legs = t.str("legs", choices=("left", "all"))
    terrain = t.str("terrain")
    over = t.strs("firmware_overrides")
    t.strs("faults", default=[])  # fault specs, read by tools/lockstep_runner.py (docs/faults.md)
    t.done()
    if drive_start < enable:
        raise t.error("drive_start_s", f"must not be before enable_at_s ({enable} s)")
    ground = load_terrain(terrain)  # a bad file is one TerrainError line naming row and problem
    check_terrain(ground, ctx["max_slope"], ctx["max_height_m"])
    tracking = set(LEFT if legs == "left" else (*LEFT, *RIGHT)) if impedance != "off" else set()
    missions = tuple(
        LegMission(
            controller=ctx["controller"],
            outer=impedance if i in tracking else "off",
            reference=Hold(),
        )
        for i in range(4)
    )
    context = {
        "bumps": {"left": _bumps(ground, 0), "right": _bumps(ground, 1)},
        "tracking_legs": sorted(tracking),
        "drive_start_s": drive_start,
        "terrain": terrain if not Path(terrain).exists() else str(Path(terrain).resolve()),
    }
    return Setup(
        "robot", profile, duration, enable, missions, over,
        terrain=terrain, drive_speed_mps=speed, drive_start_s=drive_start, context=context,
    )


def check_terrain(ground, max_slope: float, max_height_m: float) -> None:
    """Refuse ground the robot cannot roll over: steeper than its tyres' friction cone (tan θ > μ:
    the wheel slips back, the simulation tips the body over) or taller than a strut's stroke (no
    leg absorbs it)."""
    x, z = ground.x_m, ground.z_m
    slope = np.abs(np.diff(z, axis=1)) / np.diff(x)
    if slope.size and slope.max() > max_slope:
        side, i = np.unravel_index(int(np.argmax(slope)), slope.shape)
        raise TerrainError(
            f"terrain '{ground.name}': slope {slope[side, i]:.3g} at x = {x[i]:.3g} m "
            f"({('left', 'right')[side]}) is steeper than the tyres can climb (friction "
            f"coefficient {max_slope:g}, plant/robot.toml contact.friction_coeff)")
    height = float(np.abs(z).max())
    if height > max_height_m:
        raise TerrainError(f"terrain '{ground.name}': {height:.3g} m high, more than a strut's "
                           f"stroke ({max_height_m:.3g} m, plant/robot.toml strut)")


def _bumps(ground, side: int, min_height_m: float = 0.005) -> list[list[float]]:
    """[x_start, x_end] of every stretch where the side's ground is above `min_height_m`."""
    x = ground.x_m
    up = ground.z_m[side] > min_height_m
    out, start = [], None
    for i, u in enumerate(up):
        if u and start is None:
            start = float(x[i])
        elif not u and start is not None:
            out.append([start, float(x[i])])
            start = None
    if start is not None:
        out.append([start, float(x[-1])])
    return out


def _ptp(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"min": math.nan, "max": math.nan, "p2p": math.nan}
    return {"min": float(a.min()), "max": float(a.max()), "p2p": float(a.max() - a.min())}


def _metrics(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    ctx = json.loads(meta.get("scenario_context", "{}"))
    t = series.t_s(TRUTH)
    rolling = t >= ctx.get("drive_start_s", 0.0)
    pose = series.field(TRUTH, "body_pose")
    out: dict[str, Any] = {}
    for name, j in (("pitch", 4), ("roll", 3)):
        for k, v in _ptp(np.degrees(pose[rolling, j])).items():
            out[f"{name}_{k}_deg"] = v
    if series.has(IMU) and series.count(IMU):
        ti = series.t_s(IMU)
        keep = ti >= ctx.get("drive_start_s", 0.0)
        for name in ("pitch", "roll"):
            for k, v in _ptp(np.degrees(series.field(IMU, name)[keep])).items():
                out[f"imu_{name}_{k}_deg"] = v
    support = series.field(TRUTH, "support_n")
    for i in ctx.get("tracking_legs", []):
        ctl = f"/fw/leg{i}/control"
        tc = series.t_s(ctl)
        target = np.interp(t, tc, series.field(ctl, "f_target"))
        err = support[rolling, i] - target[rolling]
        f_ref = float(np.median(target[rolling])) if rolling.any() else math.nan
        rms = float(np.sqrt(np.mean(err**2))) if err.size else math.nan
        mx = float(np.max(np.abs(err))) if err.size else math.nan
        leg = LEG_NAMES[i]
        out[f"{leg}_force_target_n"] = f_ref
        out[f"{leg}_force_rms_n"] = rms
        out[f"{leg}_force_max_n"] = mx
        out[f"{leg}_force_rms_pct"] = 100.0 * rms / f_ref if f_ref else math.nan
        out[f"{leg}_force_max_pct"] = 100.0 * mx / f_ref if f_ref else math.nan
    wheel_x = series.field(TRUTH, "wheel_x_m")
    z = series.field(TRUTH, "legs.*.plate_pose")[:, :, 2]
    bumps = ctx.get("bumps", {})
    for i, leg in enumerate(LEG_NAMES):
        side = bumps.get("left" if i in LEFT else "right", [])
        for b, (x0, x1) in enumerate(side, start=1):
            on = (wheel_x[:, i] >= x0) & (wheel_x[:, i] <= x1)
            before = wheel_x[:, i] < x0
            if not on.any() or not before.any():
                out[f"{leg}_elongation_bump{b}_cm"] = math.nan
                continue
            # signed extreme (elongation > 0 = plate down): over a bump the leg retracts, and
            # the max of (z_before - z) only ever saw the ~0 cm at the bump's edge
            d = float(z[before, i][-1]) - z[on, i]
            out[f"{leg}_elongation_bump{b}_cm"] = 100.0 * float(d[np.argmax(np.abs(d))])
    for b, (x0, x1) in enumerate(bumps.get("left", []), start=1):
        first = np.flatnonzero(wheel_x[:, 0] >= x0)
        last = np.flatnonzero(wheel_x[:, 1] <= x1)
        if first.size and last.size and last[-1] + 1 < len(t):
            out[f"bump{b}_time_s"] = float(t[last[-1] + 1] - t[first[0]])
            out[f"bump{b}_from_s"] = float(t[first[0]])
        else:
            out[f"bump{b}_time_s"] = math.nan
    az = series.field(TRUTH, "body_accel_z")[rolling]
    out["body_accel_z_rms_mps2"] = (
        float(np.sqrt(np.mean((az - az.mean()) ** 2))) if az.size else math.nan)
    out["distance_m"] = float(series.field(TRUTH, "distance_m")[-1])
    return out


SPEED_BUMPS = Scenario(
    "speed-bumps", _build, _metrics, TOPICS,
    (f"{TRUTH}.body_pose.4", f"{TRUTH}.body_pose.3", f"{TRUTH}.support_n"),
    ("pitch_p2p_deg", "roll_p2p_deg", "pitch_min_deg", "pitch_max_deg", "roll_min_deg",
     "roll_max_deg"),
    plant="robot",
)
