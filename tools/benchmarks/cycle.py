"""Whole lockstep cycle: plant substeps + virtual buses + firmware + recorder, per 3 ms tick.

Times every `Lockstep.step` of a real scenario run (the recorder included), and reports the
firmware's own compute per cycle from its executive (sync + compute + write phases), so the
DESIGN.md budgets can be checked: lockstep cycle <= 0.6 ms mean for the whole robot, firmware
p99 <= 1.0 ms, single-leg run >= 20x real time.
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


def _timed_run(scenario: str, duration_s: float, overrides: tuple[str, ...] = ()) -> dict:
    samples: list[int] = []
    original = harness.Lockstep.step

    def step(self) -> None:
        t0 = time.perf_counter_ns()
        original(self)
        samples.append(time.perf_counter_ns() - t0)

    harness.Lockstep.step = step
    try:
        with tempfile.TemporaryDirectory() as d:
            res = run_scenario(
                RunRequest(
                    scenario, overrides=overrides, duration_s=duration_s, out=Path(d) / "bench.mcap"
                )
            )
    finally:
        harness.Lockstep.step = original
    fig = summarize_ns(samples[10:])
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
