"""The lockstep runtime: one scenario on the simulated plant over virtual CAN buses, in sim time.

`run_scenario(request)` is what `wheelleg run`, `reproduce`, sweeps and the tests call. The run
is assembled by `tools.assembly.plan_run` (the same plan `deploy` uses); the ticks are driven by
`tools.harness.Lockstep`. The metrics are computed by the scenario's metric function from the
very messages written to the log (kept in memory for the topics the metrics read), so
`wheelleg log report` on the log gives the same numbers.
"""

from __future__ import annotations

import gc
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware.app import Firmware
from firmware.clock import SimClock
from firmware.executive import ExecutiveStats
from firmware.modes import Mode, Transition
from firmware.telemetry import BufferedTelemetry
from plant.devices import PlantGateway
from tools.assembly import RunPlan, check_seed, check_writable, plan_run
from tools.errors import UsageError
from tools.faults import FaultInjector, parse_faults
from tools.foxglove.live import open_live
from tools.foxglove.record import attach_scene, scene_shape
from tools.harness import BusNetwork, Lockstep
from tools.lockstep_capture import Capture, FrameLog, Tee, firmware_ids
from tools.logtools.plot import plot_log
from tools.logtools.report import SUMMARY_TOPIC, summary_message, summary_schema
from tools.logtools.timebase import default_start_ns
from tools.output import to_jsonable
from tools.precompile import load_kernels
from tools.recorder import Recorder
from tools.run_metadata import run_metadata
from tools.truth import TRUTH_TOPIC, truth_message, truth_schema

PROGRESS_MIN_TICKS = 2000
"""Runs shorter than this many ticks print no progress bar (they end before one would help)."""


@dataclass
class RunRequest:
    """What the user asked for (CLI flags)."""

    scenario: str
    controller: str = "mpc"
    overrides: Sequence[str] = ()
    duration_s: float | None = None
    seed: int = 1
    out: Path | None = None
    progress: bool = False
    extra_scenario_options: Sequence[str] = ()  # scenario.KEY=VALUE from dedicated flags
    plot: bool = False  # write a PNG of the scenario's key signals next to the log
    faults: Sequence[str] = ()  # fault specs (tools/faults/fault_spec.py), after the scenario's
    start_time_ns: int = field(default_factory=default_start_ns)  # log_time of sim time 0
    live_port: int | None = None  # serve the channels live on this port (0: any free one)


@dataclass
class RunResult:
    metrics: dict[str, Any]  # the scenario's metrics, then the run's timing figures
    log_path: Path
    png: Path | None = None
    final_mode: str = ""  # the firmware's mode at the end (e.g. "ACTIVE", "SAFE")
    final_reason: str = ""  # why the mission stopped (`terminal_reason`), "" if it did not


def default_log_path(scenario: str, seed: int) -> Path:
    return Path("logs") / f"{scenario}-seed{seed}.mcap"


def run_scenario(req: RunRequest) -> RunResult:
    """Plan, run and log one scenario in lockstep; the metrics and where the log went."""
    check_seed(req.seed)
    plan = plan_run(req.scenario, req.controller, req.overrides, req.duration_s,
                    req.extra_scenario_options)
    log_path = Path(req.out) if req.out is not None else default_log_path(req.scenario, req.seed)
    check_writable(log_path)
    load_kernels()  # before the ticks: a fresh installation compiles here, in two processes
    plant = make_plant(plan, req.seed)
    names, bitrate = plan.buses, plan.hal.bitrate_bps
    fault_specs = [*plan.options_doc.get("faults", ()), *req.faults]
    injector = FaultInjector(parse_faults(fault_specs, plan.protocol, names), plan.protocol,
                             req.seed)
    net = BusNetwork.open(names, bitrate, plan.hal.interface)
    # one timeline per bus shared by both ends: a frame cannot start while another is on the wire
    timelines = net.timelines
    device_plant = injector.install(net, timelines, plant)
    gateway = PlantGateway(device_plant, net.plant, plan.protocol, plan.hal, timelines=timelines)
    meta = run_metadata(req.scenario, req.seed, list(req.overrides), "sim",
                        extra={**plan.metadata(), "faults": json.dumps(fault_specs)})
    capture, live = Capture(set(plan.scenario.topics)), open_live(req.live_port)
    recorder = Recorder(log_path, metadata=meta, attachments=plan.attachments(),
                        sim_epoch_ns=req.start_time_ns)
    attach_scene(recorder, scene_shape(plan.setup, plan.robot(), plant.n_legs))
    if live is not None:
        live.attach(recorder)
    try:
        tel = Tee(recorder, capture)
        held = BufferedTelemetry(tel)  # logged after each tick, not in the firmware's phases
        clock = SimClock(0)
        fw = Firmware(plan.params, plan.protocol, plan.hal, net.firmware, clock, held,
                      plan.firmware_config(), net.tx_queues)
        transitions: list[Transition] = []
        fw.on_transition(transitions.append)
        injector.bind(clock.now_ns, held)
        tel.declare(TRUTH_TOPIC, truth_schema(plant.n_legs))
        frames = FrameLog(recorder, firmware_ids(plan.protocol))
        for bus_name, timeline in timelines.items():
            timeline.tap_frames = frames.tap_frames(bus_name)
        lock = Lockstep(plant=plant, network=net, gateway=gateway, firmware=fw, clock=clock,
                        profile=plan.profile, on_tick=_on_tick(plan, plant, frames, tel, held))
        if live is not None:
            live.wait_for_client()
        timing = _run_ticks(lock, plan, req)
        held.drain()
        metrics = to_jsonable(plan.scenario.metrics(capture.series(), meta))
        figures = to_jsonable(_run_figures(capture, fw, timing))
        _publish_summary(recorder, lock.t_ns, metrics, figures)
    finally:
        if live is not None:
            live.close()
        recorder.close()
        net.shutdown()
    png = None
    if req.plot and plan.scenario.key_signals:
        png = plot_log(log_path, list(plan.scenario.key_signals), log_path.with_suffix(".png"))[0]
    return RunResult({**metrics, **figures}, log_path, png, final_mode=figures["final_mode"],
                     final_reason=terminal_reason(transitions))


def _run_ticks(lock: Lockstep, plan: RunPlan, req: RunRequest):
    """Every tick of the run, with the boot's objects frozen out of Python's cyclic collector
    (its full collections then scan only what the run itself keeps; unfrozen after the run, so a
    sweep worker's earlier runs can still be collected)."""
    bar = _progress(plan.n_ticks, req.progress, req.scenario)
    gc.collect()
    gc.freeze()
    try:
        return lock.run(plan.n_ticks, progress=bar.update if bar else None)
    finally:
        gc.unfreeze()
        if bar:
            bar.close()


def _publish_summary(recorder: Recorder, t_ns: int, metrics: dict, figures: dict) -> None:
    """`/run/summary`: the metrics, and the run's figures under `run` (wall time: `compare` must
    not see them as a difference)."""
    summary = summary_message({**metrics, "run": figures})
    recorder.channel(SUMMARY_TOPIC, summary_schema(summary), nondeterministic_fields=("run",))
    recorder.publish(SUMMARY_TOPIC, t_ns, summary)


def terminal_reason(transitions: Sequence[Transition]) -> str:
    """Why the mission stopped: the reason of the first transition out of ACTIVE (into FAULT, or
    a degrade to braked struts in STANDBY; the later SAFE after a FAULT only confirms it), or of
    the first FAULT/SAFE before ACTIVE; "" if the run never stopped."""
    return next((t.reason for t in transitions
                 if t.mode.is_terminal or t.previous is Mode.ACTIVE), "")


def make_plant(plan: RunPlan, seed: int):
    """The scenario's plant (rig or whole robot on its terrain), seeded."""
    from plant.robot import make_rig, make_robot
    from plant.terrain import load_terrain

    robot = plan.robot()
    if plan.setup.plant == "rig":
        plant = make_rig(robot, seed)
    else:
        plant = make_robot(robot, load_terrain(plan.setup.terrain), seed)
    # the buses come from the plan: the plant must carry the IMU the plan expects (a query of
    # the IMU draws one noise sample, part of the seeded stream every log of a seed shares)
    if (plant.sample_imu() is not None) != plan.has_imu:
        raise UsageError(f"scenario '{plan.name}': plant '{plan.setup.plant}' and the plan "
                         f"disagree on the IMU")
    return plant


def _on_tick(plan: RunPlan, plant, frames: FrameLog, tel: Tee, held: BufferedTelemetry):
    """Per tick: the held telemetry and the frames to the log, the scenario's drive start, the
    plant's ground truth."""
    setup = plan.setup
    drive_at_ns = [round(setup.drive_start_s * 1e9) if setup.drive_speed_mps else None]

    def on_tick(tick: int, t_ns: int) -> None:
        held.drain()
        frames.flush()
        if drive_at_ns[0] is not None and t_ns >= drive_at_ns[0]:
            plant.set_drive_speed(setup.drive_speed_mps)  # the scenario's, not the firmware's
            drive_at_ns[0] = None
        tel.publish(TRUTH_TOPIC, t_ns, truth_message(plant.ground_truth()))

    return on_tick


def _run_figures(capture: Capture, fw, timing) -> dict[str, Any]:
    st = np.asarray(capture.solve_times)
    return {
        "mpc_solve_time_p50_us": float(np.median(st) * 1e6) if st.size else None,
        "mpc_solve_time_p99_us": float(np.percentile(st, 99) * 1e6) if st.size else None,
        "qp_status_counts": dict(capture.status),
        **_executive_figures(fw.executive_stats()),
        "final_mode": fw.mode.value,
        "real_time_factor": timing.real_time_factor,
        "sim_s": timing.sim_s,
        "wall_s": timing.wall_s,
    }


def _progress(total: int, enabled: bool, desc: str):
    if not enabled or total < PROGRESS_MIN_TICKS:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="tick", file=sys.stderr, leave=False, disable=None)


def _executive_figures(stats: ExecutiveStats) -> dict[str, Any]:
    """The executive's overrun and cycle-time figures of a run."""
    return {
        "overruns": {t.name: t.overruns for t in stats.tasks},
        "cycle_overruns": stats.cycle.overruns,
        "firmware_cycle_mean_us": stats.cycle.mean_ns / 1e3,
        "firmware_cycle_p99_us": stats.cycle.p99_ns / 1e3,
    }
