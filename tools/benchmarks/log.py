"""Benchmark group "log": what full logging costs per whole-robot cycle, and how big logs get.

A realistic cycle (`tools.logtools.synthetic`: 53 frames + 4 x estimate/control, IMU, executive,
plant truth, HAL counters every 100 cycles) is generated up front; then each case is timed per
cycle. "sink only" calls a sink that drops everything (the calling loop's own cost); "recorder"
writes a real MCAP file with zstd chunks and the 1 s flush cadence. Their difference is the
recorder's cost per simulated cycle. Sizes are measured on a recorded file, scaled to one minute
of sim time at the 3 ms profile.
"""

from __future__ import annotations

import tempfile
import time
from itertools import count, groupby
from pathlib import Path
from typing import Any

from tools.benchmarks.timing import measure, measure_ab, summarize_ns
from tools.logtools.log_format import encode_message
from tools.logtools.synthetic import SyntheticRobot, record_cycles, schemas
from tools.recorder import Recorder

NAME = "log"
HELP = "MCAP recorder: µs per whole-robot cycle (with/without), encoding, MB per sim minute"
PERIOD_NS = 3_000_000
POOL = 400  # distinct cycles generated; reused with shifted times


class _NullSink:
    def declare(self, *a: Any) -> None: ...
    def frame(self, *a: Any) -> None: ...
    def publish(self, *a: Any) -> None: ...


def _pool(n: int) -> list[tuple[list, list]]:
    return list(SyntheticRobot(seed=0).cycles(n))


def _replayed(items: list) -> Any:
    """An endless replay of `items`, one cycle each: (item, time shift ns), each pass later by
    the pool's span so log times keep rising."""
    span = len(items) * PERIOD_NS
    for k in count():
        yield items[k % len(items)], (k // len(items)) * span


def _cycle_runner(sink: Any, pool: list[tuple[list, list]]) -> Any:
    replay = _replayed(pool)

    def one_cycle() -> None:
        (frames, msgs), shift = next(replay)
        for bus, t, cid, data, d in frames:
            sink.frame(bus, t + shift, cid, data, d)
        for topic, t, msg in msgs:
            sink.publish(topic, t + shift, msg)

    return one_cycle


def _tick_runner(rec: Recorder, pool: list[tuple[list, list]], compiled: bool) -> Any:
    """A cycle as the lockstep harness hands it over: the frames in one `frame_batches` call
    (bus runs; `compiled=False` is its Python reference), then the telemetry."""
    tx = frozenset(cid for frames, _ in pool for _, _, cid, _, d in frames if d == "tx")
    ticks = [([(t, cid, data) for _, t, cid, data, _ in frames],
              [(bus, len(list(run))) for bus, run in groupby(f[0] for f in frames)], msgs)
             for frames, msgs in pool]
    replay = _replayed(ticks)

    def one_tick() -> None:
        (frames, spans, msgs), shift = next(replay)
        rec.frame_batches([(t + shift, cid, data) for t, cid, data in frames], spans, tx,
                          compiled=compiled)
        for topic, t, msg in msgs:
            rec.publish(topic, t + shift, msg)

    return one_tick


def _tick_cases(d: str, pool: list[tuple[list, list]], repeat: int) -> dict[str, dict]:
    """The lockstep path, compiled and reference, interleaved in one run."""
    recs = [Recorder(Path(d) / f"tick{c}.mcap", metadata={}) for c in (True, False)]
    try:
        for rec in recs:
            for topic, (schema, nondet) in schemas().items():
                rec.declare(topic, schema, nondet)
        ref, comp = measure_ab(_tick_runner(recs[1], pool, False),
                               _tick_runner(recs[0], pool, True), repeat=repeat)
    finally:
        for rec in recs:
            rec.close()
    comp["reference_median_us"] = ref["median_us"]
    return {"cycle, recorder, lockstep hand-over (frame_batches, compiled)": comp}


def run(quick: bool = False) -> dict[str, dict[str, float]]:
    repeat = 300 if quick else 3000
    pool = _pool(POOL)
    frames_per_cycle = len(pool[1][0])
    msgs_per_cycle = sum(len(f) + len(m) for f, m in pool) / len(pool)
    out: dict[str, dict[str, float]] = {}

    sink = _NullSink()
    out["cycle, sink only (no recorder)"] = measure(_cycle_runner(sink, pool), repeat=repeat)

    with tempfile.TemporaryDirectory() as d:
        with Recorder(Path(d) / "bench.mcap", metadata={"scenario": "bench"}) as rec:
            for topic, (schema, nondet) in schemas().items():
                rec.declare(topic, schema, nondet)
            one = _cycle_runner(rec, pool)
            res = measure(one, repeat=repeat, warmup=100)
            # the mean, chunk closes (compression, indexes) included: what a run really pays
            t0 = time.perf_counter_ns()
            for _ in range(repeat):
                one()
            res["mean_us"] = (time.perf_counter_ns() - t0) / repeat / 1e3
        base = out["cycle, sink only (no recorder)"]["median_us"]
        res["recorder_only_us"] = res["median_us"] - base
        res["messages_per_cycle"] = msgs_per_cycle
        res["frames_per_cycle"] = frames_per_cycle
        out["cycle, recorder (53 frames + telemetry)"] = res
        out.update(_tick_cases(d, pool, repeat))

        # where the time goes: JSON encoding of one cycle's non-frame messages
        msgs = pool[1][1]
        out["encode one cycle's telemetry (JSON)"] = measure(
            lambda: [encode_message(m) for _, _, m in msgs], repeat=repeat
        )
        # size: record a stretch of sim time, scale to a minute
        cycles = 500 if quick else 2000
        path = Path(d) / "size.mcap"
        t0 = time.perf_counter_ns()
        with Recorder(path, metadata={"scenario": "size"}) as rec:
            record_cycles(rec, SyntheticRobot(seed=1), cycles)
        wall = time.perf_counter_ns() - t0
        sim_s = cycles * PERIOD_NS * 1e-9
        size = path.stat().st_size
        fig = summarize_ns([wall / cycles])
        fig.update({
            "sim_s": sim_s,
            "mb_per_sim_minute": size / 1e6 * 60.0 / sim_s,
            "bytes_per_cycle": size / cycles,
        })
        out["file size at the 3 ms profile"] = fig
    return out
