"""A deployment: a planned mission run in real time on opened buses, logged, summarised.

`deploy(plan, specs, options, say)` builds the firmware of `plan` (tools/assembly.py) on the
buses of `specs` (tools/bus_config.py), paces it with the real-time runner, and returns the run's
summary (what `wheelleg deploy` prints and logs as `/run/summary`).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.app import Firmware
from firmware.clock import MonotonicClock
from firmware.kernels.warmup import warm_up
from firmware.telemetry import BufferedTelemetry
from tools.assembly import RunPlan
from tools.bus_config import BusSpec, open_buses
from tools.cycle_record import CycleRecorder, RecordingClock
from tools.foxglove.live import open_live
from tools.logtools.report import summary_message, summary_schema
from tools.realtime_bus import RtBus, expected_tpdo_ids
from tools.realtime_log import DeferredLog
from tools.realtime_runner import RealtimeRunner, RtOptions, RtOutcome
from tools.realtime_sched import RtScheduling, default_cpu
from tools.recorder import Recorder
from tools.run_metadata import run_metadata

RT_CHUNK_BYTES = 64 << 10
"""MCAP chunk size of a real-time log: a chunk is compressed inside one slack window (64 KiB:
~0.6 ms with zstd here; the lockstep runs' 1 MiB chunks took ~10 ms, three missed cycles)."""
BUS_ERROR_MARGIN_CYCLES = 2
"""A vanished peer must read as silent nodes (the HAL's timeout) first: the runner's own
"receive keeps failing" stop waits this many cycles longer than that."""
SUMMARY_TOPIC = "/run/summary"


@dataclass(frozen=True)
class DeployOptions:
    out: Path
    dry_run: bool = False
    safe_cycles: int = 5
    priority: int | None = 50  # SCHED_FIFO; None: normal scheduling
    cpu: int | None = None  # None: the highest permitted
    live_port: int | None = None  # serve the channels to Foxglove on 127.0.0.1 (0: any port)


def deploy(plan: RunPlan, specs: Mapping[str, BusSpec], opts: DeployOptions,
           say: Callable[[str], None]) -> tuple[RtOutcome | None, dict[str, Any]]:
    """Run `plan` in real time on `specs`; (outcome, summary). A dry run returns no outcome."""
    quiet_python_can()
    for name, s in specs.items():
        say(f"deploy: {name}: {s.describe()}")
    raw = open_buses(specs, plan.hal.bitrate_bps)
    recorder, live, buses = None, None, {}
    warm_up()  # compiled kernels loaded before the mission clock starts: boot costs no mission time
    clock = MonotonicClock()
    epoch_offset = time.time_ns() - clock.now_ns()
    try:
        if not opts.dry_run:
            live = open_live(opts.live_port)
            recorder = _recorder(plan, specs, opts.out, epoch_offset)
            if live is not None:  # fed from the recorder, written in the runner's slack
                live.attach(recorder)
        log = DeferredLog(recorder, epoch_offset)
        held = BufferedTelemetry(log)  # encoded after the cycle, in the runner's slack
        buses = {n: RtBus(n, b, clock, log=log.frame) for n, b in raw.items()}
        fw_clock = RecordingClock(clock)  # its readings, per cycle on /rt/cycle: replayable
        fw = CycleRecorder(Firmware(plan.params, plan.protocol, plan.hal, buses, fw_clock, held,
                                    plan.firmware_config()), fw_clock, log)
        for name, ids in expected_tpdo_ids(plan.protocol, fw.expected_nodes).items():
            buses[name].expected = frozenset(ids)
        if opts.dry_run:
            sent = sum(b.tx for b in buses.values())
            say(f"deploy: dry run: configuration valid, {len(buses)} bus(es) opened and closed, "
                f"{sent} frames sent")
            return None, {"dry_run": True, "frames_sent": sent,
                          "buses": {n: s.describe() for n, s in specs.items()}}
        outcome, notes = _run(plan, fw, buses, clock, log, opts, say, held)
        held.drain()
        log.drain()
        summary = _summary(outcome, notes, opts.out)
        logged = summary_message(summary)
        recorder.declare(SUMMARY_TOPIC, summary_schema(logged), ("*",))
        recorder.publish(SUMMARY_TOPIC, clock.now_ns() + epoch_offset, logged)
    finally:
        if live is not None:
            live.close()
        if recorder is not None:
            recorder.close()
        for b in (*buses.values(), *raw.values()):
            b.shutdown()  # safe twice
    return outcome, summary


def _run(plan, fw, buses, clock, log, opts: DeployOptions, say, held=None):
    rt_opts = RtOptions(
        period_ns=plan.profile.period_ns, sensor_window_ns=plan.profile.sensor_window_ns,
        duration_ns=round(plan.duration_s * 1e9), safe_cycles=opts.safe_cycles,
        bus_error_cycles=plan.hal.timeout_cycles + BUS_ERROR_MARGIN_CYCLES)
    runner = RealtimeRunner(fw, buses, clock, log, rt_opts, say=say, telemetry=held)
    cpu = None if opts.priority is None else (opts.cpu if opts.cpu is not None else default_cpu())
    with RtScheduling(opts.priority, cpu) as rt:
        for note in rt.notes:
            say(f"deploy: {note}")
        say(f"deploy: {plan.name} ({plan.controller}) for {plan.duration_s:g} s, period "
            f"{plan.profile.period_ns / 1e6:g} ms, sensor window "
            f"{plan.profile.sensor_window_ns / 1e6:g} ms")
        outcome = runner.run()
    return outcome, rt.notes


def _recorder(plan: RunPlan, specs, out: Path, epoch_offset: int) -> Recorder:
    meta = run_metadata(
        plan.name, 0, list(plan.overrides.text), "monotonic",
        extra={
            "run_kind": "deploy",
            **plan.metadata(),
            "buses": json.dumps({n: s.describe() for n, s in specs.items()}),
            "epoch_offset_ns": str(epoch_offset),
            "log_time": "firmware monotonic clock (ns since boot) + epoch_offset_ns",
        },
    )
    # chunks compressed in the slack of the writing thread: a worker thread would inherit the
    # runner's real-time priority and CPU and could hold that CPU into the next cycle
    return Recorder(out, metadata=meta, attachments=plan.attachments(with_plant=False),
                    chunk_size=RT_CHUNK_BYTES, background_compression=False)


def _summary(outcome: RtOutcome, notes, out: Path) -> dict[str, Any]:
    return {
        "outcome": outcome.kind,
        "reason": outcome.reason,
        "exit_status": outcome.exit_status,
        "safe_state_confirmed": outcome.safe_confirmed,
        "scheduling": list(notes),
        "log": str(out),
        **outcome.figures,
    }


def quiet_python_can() -> None:
    """python-can's own log lines (a socketcand receive error carries a whole traceback): first
    line only, each distinct one once; the run reports bus errors itself (RtBus counters)."""
    seen: set[str] = set()

    class _OneLine(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            text = record.getMessage().split("Traceback (most recent call last)")[0]
            first = text.splitlines()[0].strip()[:200] if text.strip() else ""
            if first in seen:
                return False
            seen.add(first)
            record.msg, record.args = first, None
            return True

    logger = logging.getLogger("can")
    if not any(isinstance(f, _OneLine) for f in logger.filters):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("deploy: python-can: %(message)s"))
        handler.addFilter(_OneLine())
        logger.addHandler(handler)
        logger.propagate = False
        logger.setLevel(logging.WARNING)
