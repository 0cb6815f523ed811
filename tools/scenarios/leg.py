"""The paper's single-leg rig scenarios (DESIGN.md): leg-step, leg-sine, leg-attitude, leg-bezier.

The rig is the ADAMS set-up of Sec. 4: base fixed, moving plate hanging free. Metrics use the
plant's ground truth (the plate's true pose in A), never the firmware's own estimate, and the
reference the firmware logged (`/fw/leg0/control.ref`) or the scenario's own reference function.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from firmware.app import LegMission
from firmware.references import NEUTRAL_POSE, BezierSwing, Hold, PreMove, ShapedStep, Sine, Step
from hal.config import Table
from tools.geometry_report import accel_limits, min_step_time
from tools.logtools.series import LogSeries
from tools.scenarios.base import Scenario, Setup
from tools.scenarios.signal_metrics import (
    saturated_time,
    sine_metrics,
    step_metrics,
    tracking_error,
)

TRUTH = "/plant/truth"
CONTROL = "/fw/leg0/control"
TOPICS = (TRUTH, CONTROL)


def _ns(s: float) -> int:
    return round(s * 1e9)


def _common(t: Table) -> tuple[str, float, float, tuple[str, ...]]:
    t.str("summary")
    profile = t.str("profile", choices=("hardware", "paper-sim"))
    duration = t.float("duration_s", "s", positive=True)
    enable = t.float("enable_at_s", "s", nonneg=True)
    t.strs("faults", default=[])  # fault specs, read by tools/lockstep_runner.py (docs/faults.md)
    return profile, duration, enable, t.strs("firmware_overrides")


def _setup(t: Table, ctx: dict[str, Any], reference, context: dict | None = None) -> Setup:
    profile, duration, enable, over = _common(t)
    within = t.float("saturation_within_n", "N", nonneg=True)
    t.done()
    mission = LegMission(controller=ctx["controller"], outer="off", reference=reference)
    sat = {"force_limit_n": ctx["force_limit_n"], "saturation_within_n": within,
           "enable_at_s": enable}
    return Setup("rig", profile, duration, enable, (mission,), over,
                 context={**(context or {}), **sat})


def _with_saturation(metrics):
    """A leg metric function plus `saturated_s`: the time (s, from enable) any strut's |command|
    is within `saturation_within_n` of the firmware's force limit."""

    def with_saturation(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
        out = metrics(series, meta)
        ctx = json.loads(meta.get("scenario_context", "{}"))
        if "force_limit_n" in ctx and series.has(CONTROL) and series.count(CONTROL):
            tc = series.t_s(CONTROL)
            on = tc >= ctx["enable_at_s"]
            out["saturated_s"] = saturated_time(tc[on], series.field(CONTROL, "command")[on],
                                                ctx["force_limit_n"], ctx["saturation_within_n"])
        return out

    return with_saturation


def _truth_pose(series: LogSeries) -> tuple[np.ndarray, np.ndarray]:
    t = series.t_s(TRUTH)
    poses = series.field(TRUTH, "legs.*.plate_pose")
    return t, poses.reshape(len(t), -1)[:, :6]


def _opts(meta: dict[str, str]) -> dict[str, Any]:
    return json.loads(meta.get("scenario_options", "{}"))


# -- leg-step -------------------------------------------------------------------------------------
def _build_step(t: Table, ctx: dict[str, Any]) -> Setup:
    axis = t.str("axis", choices=("x", "y", "z"))
    amp = t.float("amplitude_m", "m")
    t0 = _ns(t.float("step_at_s", "s", nonneg=True))
    shaped = t.bool("shaped")
    frac = t.float("shape_accel_fraction", "-", positive=True, max=1.0)
    v_max = t.float("shape_vel_max_mps", "m/s", positive=True)
    if shaped:
        geom, plate = ctx["geometry"], ctx["plate"]
        limit = ctx["force_limit_n"]
        worst = min(
            min(-lo, hi)
            for x in np.linspace(0.0, amp, 7)
            for lo, hi, _ in [accel_limits(geom, plate, float(x), limit)]
        )
        ref = ShapedStep(axis, amp, frac * worst, v_max, t0_ns=t0)
    else:
        ref = Step(axis, amp, t0_ns=t0)
    context = {}
    if axis == "x":
        lim = min_step_time(ctx["geometry"], ctx["plate"], abs(amp), ctx["force_limit_n"])
        context["min_rise_time_10_90_s"] = lim["rise_time_10_90_s"]
        context["min_step_time_s"] = lim["min_time_s"]
    return _setup(t, ctx, ref, context)


def _metrics_step(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    o = _opts(meta)
    axis = ("x", "y", "z").index(o["axis"])
    t, pose = _truth_pose(series)
    y = pose[:, axis] - NEUTRAL_POSE[axis]
    out = step_metrics(t, y, o["step_at_s"], o["amplitude_m"])
    ctx = json.loads(meta.get("scenario_context", "{}"))
    t_min = ctx.get("min_rise_time_10_90_s")
    if ctx.get("min_step_time_s") is not None:
        out["min_step_time_s"] = ctx["min_step_time_s"]
    if t_min:
        out["min_rise_time_10_90_s"] = t_min
        if "rise_time_s" in out:
            out["rise_time_ratio"] = out["rise_time_s"] / t_min
    out.update(_qp_metrics(series))
    return out


# -- leg-sine / leg-attitude ----------------------------------------------------------------------
def _build_sine(t: Table, ctx: dict[str, Any]) -> Setup:
    t.float("settle_s", "s", nonneg=True)
    axis = t.str("axis", choices=("roll", "pitch", "yaw"))
    amp = t.float("amplitude_rad", "rad")
    freq = t.float("frequency_hz", "Hz", positive=True, max=50.0)
    return _setup(t, ctx, Sine(axis, amp, freq, t0_ns=0))


def _metrics_sine(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    o = _opts(meta)
    axis = ("x", "y", "z", "roll", "pitch", "yaw").index(o["axis"])
    t, pose = _truth_pose(series)
    ref = Sine(o["axis"], o["amplitude_rad"], o["frequency_hz"])
    ref_y = np.array([ref.sample(round(s * 1e9))[axis] for s in t])
    out = sine_metrics(t, pose[:, axis], ref_y, o["frequency_hz"], o["settle_s"])
    out["frequency_hz"] = o["frequency_hz"]
    out.update(_qp_metrics(series))
    return out


# -- leg-bezier -----------------------------------------------------------------------------------
def _build_bezier(t: Table, ctx: dict[str, Any]) -> Setup:
    start = _ns(t.float("start_at_s", "s", nonneg=True))
    chord = t.float("chord_m", "m", positive=True)
    arch = t.float("arch_m", "m", nonneg=True)
    swing = _ns(t.float("swing_s", "s", positive=True))
    pre = _ns(t.float("premove_at_s", "s", nonneg=True))
    if not pre < start:
        raise t.error("premove_at_s", f"must be before start_at_s ({start * 1e-9} s)")
    # the swing starts at A = neutral - chord/2 in X: get there smoothly from the neutral pose
    ref = PreMove(BezierSwing(chord, arch, swing, t0_ns=start), pre, start)
    return _setup(t, ctx, ref)


def _metrics_bezier(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    o = _opts(meta)
    t, pose = _truth_pose(series)
    ref = BezierSwing(o["chord_m"], o["arch_m"], _ns(o["swing_s"]), t0_ns=_ns(o["start_at_s"]))
    ref_p = np.array([ref.sample(round(s * 1e9))[:3] for s in t])
    keep = t >= o["start_at_s"]
    err = tracking_error(ref_p[keep], pose[keep, :3])
    out = {f"{k[:-2]}_mm": v * 1e3 for k, v in err.items()}  # *_error_m -> *_error_mm
    out.update(_qp_metrics(series))
    return out


# -- hold -----------------------------------------------------------------------------------------
def _build_hold(t: Table, ctx: dict[str, Any]) -> Setup:
    return _setup(t, ctx, Hold())


def _metrics_hold(series: LogSeries, meta: dict[str, str]) -> dict[str, Any]:
    t, pose = _truth_pose(series)
    keep = t >= _opts(meta).get("enable_at_s", 0.0)
    err = np.linalg.norm(pose[keep, :3] - np.asarray(NEUTRAL_POSE[:3]), axis=1)
    out = {"max_deviation_mm": float(err.max()) * 1e3} if err.size else {}
    out.update(_qp_metrics(series))
    return out


def _qp_metrics(series: LogSeries) -> dict[str, Any]:
    if not series.has(CONTROL):
        return {}
    status = [m["mpc_status"] for m in series.messages(CONTROL)]
    active = [s for s in status if s != "none"]
    if not active:
        return {}
    solved = sum(s == "solved" for s in active)
    return {"qp_solved_pct": 100.0 * solved / len(active)}


LEG_SCENARIOS = (
    Scenario("leg-step", _build_step, _with_saturation(_metrics_step), TOPICS,
             (f"{TRUTH}.legs.0.plate_pose.0", f"{CONTROL}.ref.0", f"{CONTROL}.command.0"),
             ("rise_time_s", "overshoot_pct", "steady_state_error_pct")),
    Scenario("leg-sine", _build_sine, _with_saturation(_metrics_sine), TOPICS,
             (f"{TRUTH}.legs.0.plate_pose.4", f"{CONTROL}.ref.4"),
             ("amplitude_error", "delay_s")),
    Scenario("leg-attitude", _build_sine, _with_saturation(_metrics_sine), TOPICS,
             (f"{TRUTH}.legs.0.plate_pose.4", f"{CONTROL}.ref.4"),
             ("amplitude_error", "delay_s")),
    Scenario("hold", _build_hold, _with_saturation(_metrics_hold), TOPICS,
             (f"{TRUTH}.legs.0.plate_pose.0", f"{TRUTH}.legs.0.plate_pose.2"),
             ("max_deviation_mm",)),
    Scenario("leg-bezier", _build_bezier, _with_saturation(_metrics_bezier), TOPICS,
             (f"{TRUTH}.legs.0.plate_pose.0", f"{TRUTH}.legs.0.plate_pose.2", f"{CONTROL}.ref.0",
              f"{CONTROL}.ref.2"),
             ("max_error_mm", "rms_error_mm")),
)
