"""The sweep engine: points per minute on one worker and on the LocalCluster, engine overhead.

For speed-bump runs of a given length: the same points run (1) one by one in this process with
plain `run_scenario` calls, (2) through the engine on a one-worker cluster, (3) through the engine
on the default LocalCluster (one worker per core). Reported: points/min of (2) and (3) and their
ratio, and the engine's overhead per point, (2) minus (1) per point (scheduling, pickling, the
worker's row: reading the log's summary). Cluster start-up is timed apart, not in the rates.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from tools.runner import run_scenario
from tools.sweep.engine import Engine
from tools.sweep.plan import Point, plan
from tools.sweep.spec import load_spec
from tools.sweep.worker import run_point

NAME = "sweep"
HELP = "sweep engine: points/min on 1 worker vs the LocalCluster, overhead per point"


def _points(d: Path, duration_s: float, n: int) -> list[Point]:
    spec = d / "bench.toml"
    seeds = ", ".join(str(s) for s in range(1, n + 1))
    spec.write_text(
        f'scenario = "speed-bumps"\nseed = 1\nduration_s = {duration_s!r}\nrun_seeds = [{seeds}]\n'
    )
    return plan(load_spec(spec))


def _engine_rate(points: list[Point], workers: int) -> tuple[float, float]:
    """(points per minute, cluster start-up s) on a local cluster of `workers`."""
    t0 = time.perf_counter()
    with Engine(None, workers) as eng:
        started = time.perf_counter() - t0
        # one untimed point per worker: imports and first-run caches are start-up, not rate
        list(eng.map_unordered(run_point, points[:workers]))
        t1 = time.perf_counter()
        out = list(eng.map_unordered(run_point, points))
        wall = time.perf_counter() - t1
    assert all(r is not None and r["status"] == "ok" for _, r, _ in out), out
    return 60.0 * len(points) / wall, started


def _case(duration_s: float, n: int) -> dict[str, float]:
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        points = _points(Path(d), duration_s, n)
        run_scenario(points[0].request(Path(d) / "warm.mcap"))  # imports, caches
        t0 = time.perf_counter()
        for p in points:
            run_scenario(p.request(Path(d) / "plain.mcap"))
        plain_s = (time.perf_counter() - t0) / len(points)
    one, start_one = _engine_rate(points, 1)
    many, start_many = _engine_rate(points, cores)
    return {
        "points": len(points),
        "sim_s_per_point": duration_s,
        "plain_s_per_point": plain_s,
        "one_worker_points_per_min": one,
        "cluster_workers": cores,
        "cluster_points_per_min": many,
        "cluster_over_one_worker": many / one,
        "engine_overhead_s_per_point": 60.0 / one - plain_s,
        "cluster_start_s": start_many,
        "one_worker_start_s": start_one,
    }


def run(quick: bool) -> dict[str, dict]:
    cores = os.cpu_count() or 1
    if quick:
        return {"short speed-bumps runs (0.5 s)": _case(0.5, 2 * cores)}
    return {
        "short speed-bumps runs (2 s)": _case(2.0, 4 * cores),
        "full speed-bumps runs (24 s)": _case(24.0, 2 * cores),
    }
