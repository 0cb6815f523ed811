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
