"""`speed-bumps`: the whole robot rolls over the paper's two speed bumps (Sec. 5.2, Figs. 9-12).

Set-up: the robot stands on flat ground on braked struts; at `enable_at_s` the firmware goes
ACTIVE, every leg holding its neutral pose, and each force-tracking leg takes its measured support
force as its target (the paper's 605 N / 640 N were measured the same way); at `drive_start_s`
the wheel drives ramp to `speed_mps` and the robot rolls over the terrain (default: the built-in
bumps under the left wheels).

Options: `impedance` adaptive | constant | off (off: every leg holds its pose with its inner loop
— the passive baseline) | rigid (every leg's struts braked, the drives holding their length: a
truly rigid robot), `legs` left (LF, LH force-tracking, the right legs holding pose: the paper's
experiment) | all, `terrain` (built-in name or a CSV path), `speed_mps`; the metric definitions
`liftoff_below_n`, `saturation_within_n`, `oscillation_window_s`.

Metrics come from the plant's ground truth (and, separately, the IMU attitude the firmware saw);
docs/scenarios.md lists them with their units. A metric that does not apply to a run is absent,
never NaN (the summary keeps one type per field).
"""

from __future__ import annotations

import json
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
from tools.scenarios.signal_metrics import (
    force_error,
    sample_durations,
    saturated_time,
    time_where,
    worst_window,
)

TRUTH = "/plant/truth"
IMU = "/fw/imu"
LEG_NAMES = ("LF", "LH", "RF", "RH")
LEFT, RIGHT = (0, 1), (2, 3)
SIDES = ("left", "right")
FEATURE_MIN_M = 0.005
"""Ground higher (bump) or lower (depression) than this is a terrain feature, m."""
TOPICS = (TRUTH, IMU, *(f"/fw/leg{i}/control" for i in range(4)))


def _build(t: Table, ctx: dict[str, Any]) -> Setup:
    t.str("summary")
    profile = t.str("profile", choices=("hardware", "paper-sim"))
    duration = t.float("duration_s", "s", positive=True)
    enable = t.float("enable_at_s", "s", nonneg=True)
    drive_start = t.float("drive_start_s", "s", nonneg=True)
    speed = t.float("speed_mps", "m/s", positive=True, max=3.0)
    impedance = t.str("impedance", choices=("adaptive", "constant", "off", "rigid"))
    legs = t.str("legs", choices=("left", "all"))
    terrain = t.str("terrain")
    over = t.strs("firmware_overrides")
    t.strs("faults", default=[])  # fault specs, read by tools/lockstep_runner.py (docs/faults.md)
    liftoff = t.float("liftoff_below_n", "N", positive=True)
    within = t.float("saturation_within_n", "N", nonneg=True)
    window = t.float("oscillation_window_s", "s", positive=True)
    t.done()
    if drive_start < enable:
        raise t.error("drive_start_s", f"must not be before enable_at_s ({enable} s)")
    ground = load_terrain(terrain)  # a bad file is one TerrainError line naming row and problem
    check_terrain(ground, ctx["max_slope"], ctx["max_height_m"])
    forced = impedance in ("adaptive", "constant")
    tracking = set(LEFT if legs == "left" else (*LEFT, *RIGHT)) if forced else set()
    held = "rigid" if impedance == "rigid" else "off"
    missions = tuple(
        LegMission(
            controller=ctx["controller"],
            outer=impedance if i in tracking else held,
            reference=Hold(),
        )
        for i in range(4)
    )
    margin = ctx["wheel_radius_m"]
    context = {
        "bumps": {s: features(ground, k, +1) for k, s in enumerate(SIDES)},
        "dips": {s: features(ground, k, -1) for k, s in enumerate(SIDES)},
        "uneven": {s: uneven(ground, k, margin) for k, s in enumerate(SIDES)},
        "tracking_legs": sorted(tracking),
        "braked_legs": list(range(4)) if impedance == "rigid" else [],
        "enable_at_s": enable,
        "drive_start_s": drive_start,
        "force_limit_n": ctx["force_limit_n"],
        "liftoff_below_n": liftoff,
        "saturation_within_n": within,
        "oscillation_window_s": window,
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


def _stretches(x: np.ndarray, on: np.ndarray) -> list[list[float]]:
    """[x_start, x_end] of every run of true samples of `on` (sampled at `x`)."""
    out, start = [], None
    for xi, u in zip(x, on, strict=True):
        if u and start is None:
            start = float(xi)
        elif not u and start is not None:
            out.append([start, float(xi)])
            start = None
    if start is not None:
        out.append([start, float(x[-1])])
    return out


def features(ground, side: int, sign: int) -> list[list[float]]:
    """[x_start, x_end] (m) of the side's bumps (`sign` +1: ground above `FEATURE_MIN_M`) or
    depressions (-1: below -`FEATURE_MIN_M`)."""
    return _stretches(ground.x_m, sign * ground.z_m[side] > FEATURE_MIN_M)


def uneven(ground, side: int, margin_m: float) -> list[list[float]]:
    """[x_start, x_end] (m) of every stretch of the side's ground that is not level (a slope, or
    the step to z = 0 where a profile ends off the ground), widened by `margin_m` (a wheel meets
    a feature a radius ahead of its contact point), overlapping stretches merged."""
    x, z = ground.x_m, ground.z_m[side]
    spans = [[float(x[k]), float(x[k + 1])] for k in np.flatnonzero(np.diff(z) != 0.0)]
    spans += [[float(x[k]), float(x[k])] for k in (0, -1) if z[k] != 0.0]
    out: list[list[float]] = []
    for a, b in sorted(spans):
        a, b = a - margin_m, b + margin_m
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


def _ptp(prefix: str, a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {}
    return {f"{prefix}_min_deg": float(a.min()), f"{prefix}_max_deg": float(a.max()),
            f"{prefix}_p2p_deg": float(a.max() - a.min())}


def _inside(x: np.ndarray, spans: list[list[float]]) -> np.ndarray:
    on = np.zeros(x.shape, bool)
    for a, b in spans:
        on |= (x >= a) & (x <= b)
    return on


def _longest(t: np.ndarray, mask: np.ndarray) -> float:
    """The longest run of true samples of `mask` (s)."""
    dur = sample_durations(t)
    best = run = 0.0
    for d, m in zip(dur, mask, strict=True):
        run = run + d if m else 0.0
        best = max(best, run)
    return float(best)


def _metrics(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    ctx = json.loads(meta.get("scenario_context", "{}"))
    t = series.t_s(TRUTH)
    rolling = t >= ctx.get("drive_start_s", 0.0)
    active = t >= ctx.get("enable_at_s", 0.0)
    pose = series.field(TRUTH, "body_pose")
    out: dict[str, Any] = {}
    for name, j in (("pitch", 4), ("roll", 3)):
        out |= _ptp(name, np.degrees(pose[rolling, j]))
    if series.has(IMU) and series.count(IMU):
        keep = series.t_s(IMU) >= ctx.get("drive_start_s", 0.0)
        for name in ("pitch", "roll"):
            out |= _ptp(f"imu_{name}", np.degrees(series.field(IMU, name)[keep]))
    out |= _force_metrics(series, ctx, t, rolling)
    wheel_x = series.field(TRUTH, "wheel_x_m")
    out |= _oscillation(series, ctx, t, active, wheel_x)
    normal = series.field(TRUTH, "contact_normal_n")
    lifted = normal < ctx.get("liftoff_below_n", 0.0)
    for i, leg in enumerate(LEG_NAMES):
        out[f"{leg}_liftoff_s"] = time_where(t[active], lifted[active, i])
        out[f"{leg}_liftoff_longest_s"] = _longest(t[active], lifted[active, i])
    out |= _saturation(series, ctx)
    z = series.field(TRUTH, "legs.*.plate_pose")[:, :, 2]
    for kind in ("bump", "dip"):
        out |= _feature_metrics(kind, ctx.get(f"{kind}s", {}), t, wheel_x, z)
    az = series.field(TRUTH, "body_accel_z")[rolling]
    if az.size:
        out["body_accel_z_rms_mps2"] = float(np.sqrt(np.mean((az - az.mean()) ** 2)))
    out["distance_m"] = float(series.field(TRUTH, "distance_m")[-1])
    return out


def _force_metrics(series: LogSeries, ctx: dict, t: np.ndarray, rolling: np.ndarray) -> dict:
    """Per leg, over the rolling phase: a force-tracking leg's support-force error against its
    target (`_force_target_n`); a pose-holding or braked leg's variation about its own mean
    (`_force_mean_n`: it has no target). Keys `<LEG>_force_rms_n`, `_max_n`, `_rms_pct`,
    `_max_pct` (% of the target, or of the mean).

    In true newtons: a target lives in the load cells' (biased) space, so it is shifted by
    (reading - truth) of that leg's support at enable (`_cell_offset`): a biased cell that holds
    the true support is no error."""
    support = series.field(TRUTH, "support_n")[rolling]
    out: dict[str, float] = {}
    if not support.size:
        return out
    tracking = set(ctx.get("tracking_legs", []))
    for i, leg in enumerate(LEG_NAMES):
        if i in tracking:
            ctl = f"/fw/leg{i}/control"
            ref = np.interp(t, series.t_s(ctl), series.field(ctl, "f_target"))[rolling]
            ref = ref - _cell_offset(series, ctx, t, i)
            out[f"{leg}_force_target_n"] = float(np.median(ref))
        else:
            ref = np.full(support.shape[0], float(np.mean(support[:, i])))
            out[f"{leg}_force_mean_n"] = float(ref[0])
        out |= {f"{leg}_force_{k}": v for k, v in force_error(support[:, i], ref).items()}
    return out


def _cell_offset(series: LogSeries, ctx: dict, t: np.ndarray, i: int) -> float:
    """Leg i's support as the firmware read it (`f_meas` of its control record) minus the true
    one (N), averaged over the second half of the stand on braked struts before enable (the
    target is the reading at enable; the enable tick's own truth already moves with the
    switch to force control, and one reading's noise is ~3 N). 0 for a log without the
    reading (a synthetic one)."""
    ctl = f"/fw/leg{i}/control"
    if "f_meas" not in series.fields(ctl):
        return 0.0
    tc = series.t_s(ctl)
    t_on = ctx.get("enable_at_s", 0.0)
    stand = (tc >= 0.5 * t_on) & (tc < t_on)
    if not stand.any():
        return 0.0
    truth = np.interp(tc[stand], t, series.field(TRUTH, "support_n")[:, i])
    return float(np.mean(series.field(ctl, "f_meas")[stand] - truth))


def _oscillation(series: LogSeries, ctx: dict, t: np.ndarray, active: np.ndarray,
                 wheel_x: np.ndarray) -> dict:
    """Worst window (`oscillation_window_s`) of body roll- and pitch-rate std (rad/s) while
    ACTIVE with every wheel on level ground, its dominant frequency (Hz) and start (s)."""
    unev = ctx.get("uneven", {})
    flat = active.copy()
    for i in range(4):
        flat &= ~_inside(wheel_x[:, i], unev.get(SIDES[0] if i in LEFT else SIDES[1], []))
    rates = series.field(TRUTH, "body_twist")
    out: dict[str, float] = {}
    for name, j in (("roll", 3), ("pitch", 4)):
        w = worst_window(t, rates[:, j], ctx.get("oscillation_window_s", 1.0), flat)
        if w:
            out[f"{name}_rate_worst_std_radps"] = w["std"]
            out[f"{name}_rate_worst_freq_hz"] = w["freq_hz"]
            out[f"{name}_rate_worst_from_s"] = w["from_s"]
    return out


def _saturation(series: LogSeries, ctx: dict) -> dict:
    """Per leg whose struts take force commands: the time (s, while ACTIVE) any of its struts'
    |command| is within `saturation_within_n` of the firmware's force limit."""
    limit = ctx.get("force_limit_n")
    out: dict[str, float] = {}
    if limit is None:
        return out
    braked = set(ctx.get("braked_legs", []))
    for i, leg in enumerate(LEG_NAMES):
        ctl = f"/fw/leg{i}/control"
        if i in braked or not series.has(ctl) or not series.count(ctl):
            continue
        tc = series.t_s(ctl)
        on = tc >= ctx.get("enable_at_s", 0.0)
        out[f"{leg}_saturated_s"] = saturated_time(
            tc[on], series.field(ctl, "command")[on], limit, ctx.get("saturation_within_n", 0.0))
    return out


def _feature_metrics(kind: str, sides: dict, t: np.ndarray, wheel_x: np.ndarray,
                     z: np.ndarray) -> dict:
    """Per leg and feature k of its side: `<LEG>_elongation_<kind><k>_cm` (signed extreme of
    the plate's Z move from its level just before, + = plate down); per feature: the time it
    took, the front wheel's first contact to the hind wheel's last (`<kind><k>_time_s`,
    `<kind><k>_from_s`; left side unprefixed as the paper counts, right side `right_`)."""
    out: dict[str, float] = {}
    for i, leg in enumerate(LEG_NAMES):
        side = sides.get(SIDES[0] if i in LEFT else SIDES[1], [])
        for b, (x0, x1) in enumerate(side, start=1):
            on = (wheel_x[:, i] >= x0) & (wheel_x[:, i] <= x1)
            before = wheel_x[:, i] < x0
            if not on.any() or not before.any():
                continue
            # signed extreme: over a bump the leg retracts, into a depression it extends
            d = float(z[before, i][-1]) - z[on, i]
            out[f"{leg}_elongation_{kind}{b}_cm"] = 100.0 * float(d[np.argmax(np.abs(d))])
    for s, (front, hind), prefix in ((SIDES[0], LEFT, ""), (SIDES[1], RIGHT, "right_")):
        for b, (x0, x1) in enumerate(sides.get(s, []), start=1):
            first = np.flatnonzero(wheel_x[:, front] >= x0)
            last = np.flatnonzero(wheel_x[:, hind] <= x1)
            if first.size and last.size and last[-1] + 1 < len(t):
                out[f"{prefix}{kind}{b}_time_s"] = float(t[last[-1] + 1] - t[first[0]])
                out[f"{prefix}{kind}{b}_from_s"] = float(t[first[0]])
    return out


SPEED_BUMPS = Scenario(
    "speed-bumps", _build, _metrics, TOPICS,
    (f"{TRUTH}.body_pose.4", f"{TRUTH}.body_pose.3", f"{TRUTH}.support_n"),
    ("pitch_p2p_deg", "roll_p2p_deg", "pitch_min_deg", "pitch_max_deg", "roll_min_deg",
     "roll_max_deg", "roll_rate_worst_std_radps", "roll_rate_worst_freq_hz"),
    plant="robot",
)
