"""Whole lockstep cycle: plant substeps + virtual buses + firmware + recorder, per 3 ms tick.

Times every `Lockstep.step` of a real scenario run (the recorder included), and reports the
firmware's own compute per cycle from its executive (sync + compute + write phases), so the
DESIGN.md budgets can be checked: lockstep cycle <= 0.6 ms mean for the whole robot, firmware
p99 <= 1.0 ms, single-leg run >= 20x real time. `split_us` is where a tick's time went, mean per
tick: the firmware's phases, putting its queued frames on the wire (`tx_flush`: stamps, deliveries,
the recorder's tap), the plant's devices, the plant's integration, the end-of-tick recording and
the rest (the split's own timers, ~10 timed calls a tick, are in the tick figure too).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from tools import harness
from tools.benchmarks.timing import summarize_ns
from tools.lockstep_runner import RunRequest, run_scenario

NAME = "cycle"
HELP = "whole lockstep tick (plant + buses + firmware + recorder), real-time factor"


WARM_TICKS = 10  # left out of every figure: the first calls load compiled kernels
SPLIT = ("firmware_phases", "tx_flush", "plant_devices", "plant", "end_of_tick")


def _timed(fn, acc: dict[str, int], key: str):
    clock = time.perf_counter_ns

    def timed(*args):
        t0 = clock()
        try:
            return fn(*args)
        finally:
            acc[key] += clock() - t0

    return timed


def _timed_run(scenario: str, duration_s: float, overrides: tuple[str, ...] = ()) -> dict:
    samples: list[int] = []
    acc = dict.fromkeys(SPLIT, 0)
    original, original_init = harness.Lockstep.step, harness.Lockstep.__init__

    def step(self) -> None:
        t0 = time.perf_counter_ns()
        original(self)
        samples.append(time.perf_counter_ns() - t0)
        if len(samples) == WARM_TICKS:
            acc.update(dict.fromkeys(SPLIT, 0))

    def init(self, **kw) -> None:
        original_init(self, **kw)
        # instance attributes shadow the methods step() calls: each is timed into its share
        self.fw.run_phase = _timed(self.fw.run_phase, acc, "firmware_phases")
        self._flush_tx = _timed(self._flush_tx, acc, "tx_flush")
        self.gateway.service = _timed(self.gateway.service, acc, "plant_devices")
        self.plant.advance_to = _timed(self.plant.advance_to, acc, "plant")
        if self._on_tick is not None:
            self._on_tick = _timed(self._on_tick, acc, "end_of_tick")

    harness.Lockstep.step, harness.Lockstep.__init__ = step, init
    try:
        with tempfile.TemporaryDirectory() as d:
            res = run_scenario(
                RunRequest(
                    scenario, overrides=overrides, duration_s=duration_s, out=Path(d) / "bench.mcap"
                )
            )
    finally:
        harness.Lockstep.step, harness.Lockstep.__init__ = original, original_init
    timed = samples[WARM_TICKS:]
    fig = summarize_ns(timed)
    split = {k: v / len(timed) / 1e3 for k, v in acc.items()}
    split["rest"] = sum(timed) / len(timed) / 1e3 - sum(split.values())
    fig["split_us"] = split
    m = res.metrics
    fig["real_time_factor"] = m["real_time_factor"]
    fig["firmware_mean_us"] = m["firmware_cycle_mean_us"]
    fig["firmware_p99_us"] = m["firmware_cycle_p99_us"]
    fig["mpc_p50_us"] = m["mpc_solve_time_p50_us"]
    fig["mpc_p99_us"] = m["mpc_solve_time_p99_us"]
    return fig


def run(quick: bool) -> dict[str, dict]:
    d = 0.6 if quick else 3.0
    return {
        "tick, single leg (leg-attitude, 3 ms)": _timed_run("leg-attitude", d),
        "tick, whole robot (speed-bumps, 3 ms)": _timed_run("speed-bumps", d),
    }
