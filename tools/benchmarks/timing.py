"""Measure a callable: repeated wall-clock timings reduced to median and p99 (µs).

Benchmarks are the only place wheelleg measures speed; tests never assert on time.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def summarize_ns(samples_ns: Any) -> dict[str, float]:
    """Median, p99, min and max of a list of durations in ns, reported in µs."""
    a = np.asarray(samples_ns, dtype=float) / 1e3
    if a.size == 0:
        return {"n": 0, "median_us": float("nan"), "p99_us": float("nan")}
    return {
        "n": int(a.size),
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "min_us": float(a.min()),
        "max_us": float(a.max()),
    }


def measure(fn: Callable[[], Any], *, repeat: int = 2000, warmup: int = 50) -> dict[str, float]:
    """Call `fn` `warmup` times untimed, then `repeat` times timed one by one."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat, dtype=np.int64)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(repeat):
            t0 = time.perf_counter_ns()
            fn()
            samples[i] = time.perf_counter_ns() - t0
    finally:
        if gc_was:
            gc.enable()
    return summarize_ns(samples)


def measure_ab(
    fn_a: Callable[[], Any], fn_b: Callable[[], Any], *, repeat: int = 2000, blocks: int = 10,
    warmup: int = 20,
) -> tuple[dict[str, float], dict[str, float]]:
    """`measure` of two callables interleaved in `blocks` alternating blocks (a machine's load
    then weighs on both alike); the summaries of a and of b, b's with `ratio` = b / a median."""
    for _ in range(warmup):
        fn_a()
        fn_b()
    per = max(1, repeat // blocks)
    samples: tuple[list[int], list[int]] = ([], [])
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(blocks):
            for fn, out in ((fn_a, samples[0]), (fn_b, samples[1])):
                for _ in range(per):
                    t0 = time.perf_counter_ns()
                    fn()
                    out.append(time.perf_counter_ns() - t0)
    finally:
        if gc_was:
            gc.enable()
    a, b = summarize_ns(samples[0]), summarize_ns(samples[1])
    b["ratio"] = b["median_us"] / a["median_us"]
    return a, b
