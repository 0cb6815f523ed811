"""The sweep engine: points per minute on one worker and on the LocalCluster, engine overhead.

For speed-bump runs of a given length: the same points run (1) one by one in this process with
plain `run_scenario` calls, (2) through the engine on a one-worker cluster, (3) through the engine
on the default LocalCluster (one worker per core). Reported: points/min of (2) and (3) and their
ratio, and the engine's overhead per point in two parts: the worker's row (temporary log, reading
its summary back; `run_point` against `run_scenario` in this process, interleaved) and Dask's own
(the one-worker wall time not spent inside `run_point`). Cluster start-up is timed apart.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from tools.lockstep_runner import run_scenario
from tools.sweep.engine import Engine
from tools.sweep.plan import Point, plan
from tools.sweep.sweep_spec import load_spec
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


def _engine_rate(points: list[Point], workers: int) -> tuple[float, float, float]:
    """(points per minute, Dask's own overhead s/point, cluster start-up s) on `workers`."""
    t0 = time.perf_counter()
    with Engine(None, workers) as eng:
        started = time.perf_counter() - t0
        # one untimed point per worker: imports and first-run caches are start-up, not rate
        list(eng.map_unordered(run_point, points[:workers]))
        t1 = time.perf_counter()
        out = list(eng.map_unordered(run_point, points))
        wall = time.perf_counter() - t1
    rows = [r for _, r, _ in out]
    assert all(r is not None and r["status"] == "ok" for r in rows), out
    # wall time not spent inside run_point on a worker: scheduling, transfer, result handling
    dask_s = (wall * workers - sum(r["wall_s"] for r in rows)) / len(rows)
    return 60.0 * len(points) / wall, dask_s, started


def _case(duration_s: float, n: int) -> dict[str, float]:
    cores = os.cpu_count() or 1
    plain, wrapped = [], []
    with tempfile.TemporaryDirectory() as d:
        points = _points(Path(d), duration_s, n)
        run_scenario(points[0].request(Path(d) / "warm.mcap"))  # imports, caches
        for p in points:  # interleaved, so a change of machine load hits both alike
            t0 = time.perf_counter()
            run_scenario(p.request(Path(d) / "plain.mcap"))
            t1 = time.perf_counter()
            run_point(p)
            wrapped.append(time.perf_counter() - t1)
            plain.append(t1 - t0)
    one, dask_one, start_one = _engine_rate(points, 1)
    many, _, start_many = _engine_rate(points, cores)
    plain_s = sum(plain) / len(plain)
    wrap_s = sum(wrapped) / len(wrapped) - plain_s
    return {
        "points": len(points),
        "sim_s_per_point": duration_s,
        "plain_s_per_point": plain_s,
        "one_worker_points_per_min": one,
        "cluster_workers": cores,
        "cluster_points_per_min": many,
        "cluster_over_one_worker": many / one,
        "worker_row_overhead_s_per_point": wrap_s,  # temp log, summary read, row (same process)
        "dask_overhead_s_per_point": dask_one,  # one worker: scheduling and transfer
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
