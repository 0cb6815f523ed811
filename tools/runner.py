"""Build and run one scenario in lockstep: plant, virtual buses, firmware, recorder, metrics.

`run_scenario(request)` is what `wheelleg run` (and `reproduce`, and the tests) call. The metrics
are computed by the scenario's metric function from the very messages written to the log (kept in
memory for the topics the metrics read), so `wheelleg log report` on the log gives the same
numbers.

`--set KEY=VALUE` routing: `plant.KEY` → plant/robot.toml, `hal.KEY` → hal/hal.toml,
`scenario.KEY` → the scenario's options (tools/scenarios/scenarios.toml), anything else →
firmware/params.toml. Every override passes the same validation as the file it changes.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware.app import Firmware, FirmwareConfig
from firmware.clock import SimClock
from firmware.params import DEFAULT_PATH as FIRMWARE_PARAMS
from firmware.params import load_params
from hal.codec import load_protocol
from hal.hal_config import DEFAULT_HAL_TOML, load_hal_config
from hal.timeline import BusTimeline
from plant.devices import PlantGateway
from plant.params import DEFAULT_PATH as PLANT_PARAMS
from plant.params import load_robot
from tools.errors import UsageError
from tools.foxglove.live import open_live
from tools.foxglove.record import attach_scene, scene_shape
from tools.harness import Lockstep, VirtualNetwork
from tools.logtools.plot import plot_log
from tools.logtools.report import SUMMARY_TOPIC, summary_message, summary_schema
from tools.logtools.series import LogSeries
from tools.logtools.timebase import default_start_ns
from tools.output import to_jsonable
from tools.profiles import load_profile
from tools.recorder import Recorder, run_metadata
from tools.scenarios import get_scenario
from tools.scenarios.base import SCENARIOS_TOML
from tools.truth import TRUTH_TOPIC, truth_message, truth_schema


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
    start_time_ns: int = field(default_factory=default_start_ns)  # log_time of sim time 0
    live_port: int | None = None  # serve the channels live on this port (0: any free one)


@dataclass
class RunResult:
    metrics: dict[str, Any]  # the scenario's metrics, then the run's timing figures
    log_path: Path
    png: Path | None = None


def split_overrides(overrides: Sequence[str]) -> dict[str, list[str]]:
    """Route `KEY=VALUE` strings to the file they change (see the module docstring)."""
    out: dict[str, list[str]] = {"firmware": [], "plant": [], "hal": [], "scenario": []}
    for text in overrides:
        key = text.split("=", 1)[0].strip()
        head, _, rest = key.partition(".")
        if head in ("plant", "hal", "scenario") and rest:
            out[head].append(text.split(".", 1)[1])
        else:
            out["firmware"].append(text)
    return out


def default_log_path(scenario: str, seed: int) -> Path:
    return Path("logs") / f"{scenario}-seed{seed}.mcap"


@dataclass(frozen=True)
class Prepared:
    """A scenario resolved against its option table and every parameter file (after --set)."""

    scenario: Any
    setup: Any  # tools.scenarios.base.Setup
    params: Any  # firmware.params.FirmwareParams
    plant_params: Any  # plant.params.RobotParams
    hal: Any  # hal.hal_config.HalConfig
    protocol: Any  # hal.codec.Protocol
    options_doc: dict[str, Any]


def prepare_scenario(
    name: str, controller: str, overrides: Sequence[str], extra_scenario_options: Sequence[str] = ()
) -> Prepared:
    """Route the overrides, load and validate every parameter file, build the scenario's set-up.

    Shared by `wheelleg run` and `wheelleg deploy`, so both build the same mission.
    """
    if controller not in ("mpc", "pi"):
        raise UsageError(f"--controller must be mpc or pi (got '{controller}')")
    scen = get_scenario(name)
    routed = split_overrides(overrides)
    scen_over = [*extra_scenario_options, *routed["scenario"]]
    opts_doc = scen.options_doc(scen_over)
    fw_over = [*opts_doc.get("firmware_overrides", []), *routed["firmware"]]
    profile_name = str(opts_doc.get("profile", "hardware"))
    params = load_params(None, fw_over, period_s=load_profile(profile_name).period_s)
    plant_params = load_robot(None, routed["plant"])
    hal_cfg = load_hal_config(None, routed["hal"])
    mpc = params.controllers.mpc
    ctx = {
        "controller": controller,
        "geometry": params.geometry,
        "plate": params.plate,
        "force_limit_n": float(min(-mpc.u_min_n, mpc.u_max_n)),
    }
    setup = scen.build(scen.options(scen_over), ctx)
    return Prepared(scen, setup, params, plant_params, hal_cfg, load_protocol(), opts_doc)


def run_scenario(req: RunRequest) -> RunResult:
    prep = prepare_scenario(req.scenario, req.controller, req.overrides, req.extra_scenario_options)
    scen, setup, params, plant_params = prep.scenario, prep.setup, prep.params, prep.plant_params
    hal_cfg, protocol, opts_doc = prep.hal, prep.protocol, prep.options_doc
    profile = load_profile(setup.profile)
    duration_s = setup.duration_s if req.duration_s is None else req.duration_s
    if not duration_s > 0:
        raise UsageError(f"--duration must be positive (got {duration_s})")
    n_ticks = round(duration_s * 1e9) // profile.period_ns

    plant = _make_plant(setup, plant_params, req.seed)
    has_imu = plant.sample_imu() is not None
    bus_names = tuple(f"leg{i}" for i in range(plant.n_legs)) + (("body",) if has_imu else ())
    net = VirtualNetwork.open(bus_names, profile.bitrate_bps)
    # one timeline per bus shared by both ends: a frame cannot start while another is on the wire
    timelines = {b: BusTimeline(profile.bitrate_bps) for b in bus_names}
    gateway = PlantGateway(plant, net.plant, protocol, hal_cfg, timelines=timelines)
    log_path = Path(req.out) if req.out is not None else default_log_path(req.scenario, req.seed)
    _check_writable(log_path)
    meta = run_metadata(
        req.scenario,
        req.seed,
        list(req.overrides),
        "sim",
        extra={
            "controller": req.controller,
            "profile": profile.name,
            "duration_s": repr(duration_s),
            "scenario_options": json.dumps(_jsonable(opts_doc)),
            "scenario_context": json.dumps(setup.context),
        },
    )
    attachments = [
        ("scenarios.toml", SCENARIOS_TOML.read_bytes(), "application/toml"),
        ("firmware_params.toml", FIRMWARE_PARAMS.read_bytes(), "application/toml"),
        ("robot.toml", PLANT_PARAMS.read_bytes(), "application/toml"),
        ("hal.toml", DEFAULT_HAL_TOML.read_bytes(), "application/toml"),
        ("wheelleg.dbc", protocol.dbc_text.encode(), "text/x-dbc"),
    ]
    capture = _Capture(set(scen.topics))
    live = open_live(req.live_port)
    recorder = Recorder(
        log_path, metadata=meta, attachments=attachments, sim_epoch_ns=req.start_time_ns
    )
    attach_scene(recorder, scene_shape(setup, plant_params, plant.n_legs))
    if live is not None:
        live.attach(recorder)
    try:
        tel = _Tee(recorder, capture)
        clock = SimClock(0)
        fw_cfg = FirmwareConfig(
            period_ns=profile.period_ns,
            actuation_delay_ns=profile.sensor_window_ns + profile.compute_latency_ns,
            missions=setup.missions,
            use_imu=has_imu,
            enable_at_ns=round(setup.enable_at_s * 1e9),
        )
        fw = Firmware(params, protocol, hal_cfg, net.firmware, clock, tel, fw_cfg, timelines)
        tel.declare(TRUTH_TOPIC, truth_schema(plant.n_legs))
        tx_ids = _firmware_ids(protocol)

        frames = _FrameLog(recorder, tx_ids)
        for bus_name, timeline in timelines.items():
            timeline.tap = frames.tap(bus_name)

        drive_at_ns = round(setup.drive_start_s * 1e9) if setup.drive_speed_mps else None

        def on_tick(tick: int, t_ns: int) -> None:
            nonlocal drive_at_ns
            frames.flush()
            if drive_at_ns is not None and t_ns >= drive_at_ns:
                plant.set_drive_speed(setup.drive_speed_mps)  # the scenario's, not the firmware's
                drive_at_ns = None
            tel.publish(TRUTH_TOPIC, t_ns, truth_message(plant.ground_truth()))

        lock = Lockstep(
            plant=plant,
            network=net,
            gateway=gateway,
            firmware=fw,
            clock=clock,
            profile=profile,
            on_tick=on_tick,
        )
        if live is not None:
            live.wait_for_client()
        bar = _progress(n_ticks, req.progress, req.scenario)
        timing = lock.run(n_ticks, progress=bar.update if bar else None)
        if bar:
            bar.close()
        metrics = to_jsonable(scen.metrics(capture.series(), meta))
        figures = to_jsonable(_run_figures(capture, fw, timing))
        # the run's own figures depend on wall time: `compare` must not see them as a difference
        summary = summary_message({**metrics, "run": figures})
        recorder.channel(SUMMARY_TOPIC, summary_schema(summary), nondeterministic_fields=("run",))
        recorder.publish(SUMMARY_TOPIC, lock.t_ns, summary)
    finally:
        if live is not None:
            live.close()
        recorder.close()
        net.shutdown()
    png = None
    if req.plot and scen.key_signals:
        png = plot_log(log_path, list(scen.key_signals), log_path.with_suffix(".png"))[0]
    return RunResult(metrics={**metrics, **figures}, log_path=log_path, png=png)


def _make_plant(setup, plant_params, seed: int):
    from plant.robot import make_rig, make_robot
    from plant.terrain import load_terrain

    if setup.plant == "rig":
        return make_rig(plant_params, seed)
    return make_robot(plant_params, load_terrain(setup.terrain), seed)


class _FrameLog:
    """Frames seen by the bus timelines' taps, written to the recorder once per tick.

    Buffering keeps the recorder's encoding out of the firmware tasks that send the frames (so the
    executive's execution times are the firmware's own); the frames and stamps are unchanged.
    """

    def __init__(self, recorder: Recorder, tx_ids: set[int]) -> None:
        self._rec = recorder
        self._tx = tx_ids
        self._pending: list[tuple[str, int, int, bytes]] = []

    def tap(self, bus: str):
        pending = self._pending

        def tap(msg, t_ns: int) -> None:
            pending.append((bus, t_ns, msg.arbitration_id, bytes(msg.data)))

        return tap

    def flush(self) -> None:
        rec, tx = self._rec, self._tx
        for bus, t_ns, can_id, data in self._pending:
            rec.frame(bus, t_ns, can_id, data, "tx" if can_id in tx else "rx")
        self._pending.clear()


def _firmware_ids(protocol) -> set[int]:
    """Arbitration ids the firmware sends (SYNC and the RPDO commands)."""
    ids = {protocol.sync.frame_id}
    ids.update(protocol.node_message(n, "RPDO").frame_id for n in protocol.cylinders)
    return ids


def _check_writable(path: Path) -> None:
    if path.exists() and path.is_dir():
        raise UsageError(f"--out {path}: is a directory")
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UsageError(f"--out {path}: cannot create folder: {e.strerror}") from None


def _jsonable(doc: dict) -> dict:
    return json.loads(json.dumps(doc, default=str))


class _Capture:
    """Keeps (t_ns, JSON-roundtripped msg) for the topics the metrics read."""

    def __init__(self, topics: set[str]) -> None:
        self._topics = topics
        self.records: dict[str, tuple[list[int], list[dict]]] = {t: ([], []) for t in topics}
        self.solve_times: list[float] = []
        self.status: dict[str, int] = {}

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        if topic.endswith("/control"):
            st = msg.get("mpc_status", "none")
            if st != "none":
                self.status[st] = self.status.get(st, 0) + 1
                self.solve_times.append(msg.get("mpc_solve_time_s", 0.0))
        if topic in self._topics:
            ts, ms = self.records[topic]
            ts.append(t_ns)
            ms.append(dict(msg))  # publishers put fresh values in their reused dicts

    def series(self) -> LogSeries:
        return LogSeries(self.records)


class _Tee:
    """Telemetry to the recorder and the in-memory capture."""

    def __init__(self, recorder: Recorder, capture: _Capture) -> None:
        self._rec = recorder
        self._cap = capture

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        self._rec.declare(topic, schema, nondeterministic_fields)

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        self._rec.publish(topic, t_ns, msg)
        self._cap.publish(topic, t_ns, msg)


def _run_figures(capture: _Capture, fw: Firmware, timing) -> dict[str, Any]:
    st = np.asarray(capture.solve_times)
    ex = fw.executive.stats()
    return {
        "mpc_solve_time_p50_us": float(np.median(st) * 1e6) if st.size else None,
        "mpc_solve_time_p99_us": float(np.percentile(st, 99) * 1e6) if st.size else None,
        "qp_status_counts": dict(capture.status),
        "overruns": {k: v["overruns"] for k, v in ex["tasks"].items()},
        "cycle_overruns": ex["cycle"]["overruns"],
        "firmware_cycle_mean_us": ex["cycle"]["mean_ns"] / 1e3,
        "firmware_cycle_p99_us": ex["cycle"]["p99_ns"] / 1e3,
        "final_mode": fw.mode.value,
        "real_time_factor": timing.real_time_factor,
        "sim_s": timing.sim_s,
        "wall_s": timing.wall_s,
    }


def _progress(total: int, enabled: bool, desc: str):
    if not enabled or total < 2000:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="tick", file=sys.stderr, leave=False, disable=None)
