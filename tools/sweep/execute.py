"""`wheelleg sweep SPEC.toml`: plan, validate, run every point on the engine, keep the table.

The table is rewritten (atomically) as points finish, so an interrupted or killed sweep leaves
every finished point on disk; `resume` reads it and runs only the points not finished there (a
failed point runs again). A lost task (worker died `allowed_failures` times) is recorded as a
failed point with Dask's error line, like a run that raised.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from tools.errors import UsageError
from tools.lockstep_runner import RunRequest, RunResult, run_scenario
from tools.sweep.criteria import Criterion, parse_criterion, pass_fraction
from tools.sweep.engine import Engine
from tools.sweep.plan import Point, plan
from tools.sweep.settings import settings
from tools.sweep.summary import MetricSummary, summarize
from tools.sweep.sweep_spec import SweepSpec, load_spec
from tools.sweep.table import FIRST as BOOKKEEPING
from tools.sweep.table import LAST, read_table, write_table
from tools.sweep.worker import FIGURES_PREFIX, base_row, error_line, run_point


@dataclass
class SweepOutcome:
    spec: SweepSpec
    points: list[Point]
    rows: list[dict[str, Any]]
    meta: dict[str, Any]
    table: Path
    ran: int  # points run now (the rest came from the resumed table)
    criteria: tuple[Criterion, ...]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] != "ok"]

    @property
    def metrics(self) -> list[str]:
        return list(self.meta["metrics"])

    def summary(self) -> list[MetricSummary]:
        """Per metric: median, p5/p95 and the worst finished point with its command."""
        return summarize(self.rows, self.metrics, self.criteria)

    def pass_fraction(self) -> float:
        """Fraction of the table's points meeting every criterion (nan for an empty table)."""
        return pass_fraction(self.rows, self.criteria)

    def as_json(self, summary: list[MetricSummary]) -> dict[str, Any]:
        """The outcome as one JSON object (`--json`)."""
        return {
            "table": str(self.table),
            "points": len(self.rows),
            "ran": self.ran,
            "failed": len(self.failed),
            "summary": [asdict(s) for s in summary],
        }


def default_table(spec: SweepSpec) -> Path:
    return Path("logs") / "sweeps" / f"{spec.name}.parquet"


@dataclass(frozen=True)
class SweepOptions:
    """How a sweep runs (the `wheelleg sweep` flags of the same names)."""

    out: Path | None = None  # the results table (default `default_table`)
    scheduler: str | None = None  # an existing Dask scheduler's address (default: a local one)
    workers: int | None = None  # local cluster size (default: cores)
    keep_logs: Path | None = None  # keep every point's log in this folder
    csv: bool = False  # also write the table as CSV
    resume: bool = False  # run only the points not finished in `out`
    progress: bool = False  # a progress bar on a terminal
    points: str | None = None  # "0-3,17": only these points (same ids: a later resume keeps them)
    seed: int | None = None  # the sweep's own seed instead of the file's: fresh draws, same plan


def run_sweep(
    spec_path: str | Path,
    opts: SweepOptions = SweepOptions(),
    runner: Callable[[RunRequest], RunResult] = run_scenario,
) -> SweepOutcome:
    """Run the sweep; every input mistake is raised before the first point starts."""
    spec = load_spec(spec_path)
    if opts.seed is not None:
        if opts.seed < 0:
            raise UsageError(f"--seed {opts.seed}: must be a non-negative integer")
        spec = replace(spec, seed=opts.seed)
    criteria = tuple(parse_criterion(c) for c in spec.criteria)
    points = plan(spec)
    table = opts.out or default_table(spec)
    if table.suffix != ".parquet":
        raise UsageError(f"--out {table}: the results table is a .parquet file")
    if table.exists() and not opts.resume:
        raise UsageError(f"{table}: exists; --resume to continue it, or another --out")
    done = _resumed(table, points) if opts.resume and table.exists() else {}
    try:
        table.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {table}: cannot create folder: {e.strerror}") from None
    if opts.keep_logs is not None:
        try:
            opts.keep_logs.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UsageError(f"--keep-logs {opts.keep_logs}: cannot create folder: {e}") from None
    meta = _meta(spec, criteria)
    rows = list(done.values())
    chosen = parse_points(opts.points, len(points)) if opts.points is not None else None
    todo = [
        p for p in points if p.point_id not in done and (chosen is None or p.index in chosen)
    ]
    if todo:
        n = opts.workers if opts.workers is not None or opts.scheduler else min(len(todo), _cores())
        with Engine(opts.scheduler, n) as eng:
            _run(eng, todo, rows, meta, table, opts, runner, spec.name)
    _note_columns(meta, rows)
    write_table(table, rows, meta, opts.csv)
    rows.sort(key=lambda r: r["point"])
    return SweepOutcome(spec, points, rows, meta, table, len(todo), criteria)


def _run(eng, todo, rows, meta, table, opts: SweepOptions, runner, name) -> None:
    from tqdm import tqdm

    flush_s = settings().flush_interval_s
    off = None if opts.progress else True  # None: shown on a terminal only
    bar = tqdm(total=len(todo), desc=name, unit="point", file=sys.stderr, disable=off)
    last = time.monotonic()
    failed = 0
    logs = str(opts.keep_logs) if opts.keep_logs is not None else None
    try:
        for i, row, err in eng.map_unordered(run_point, todo, logs, runner):
            if err is not None:  # the task itself was lost (worker died, cluster gone)
                row = {**base_row(todo[i]), "status": "failed", "error": error_line(err)}
            failed += row["status"] != "ok"
            rows.append(row)
            bar.update(1)
            bar.set_postfix(failed=failed, refresh=False)
            if time.monotonic() - last >= flush_s:
                _note_columns(meta, rows)
                write_table(table, rows, meta, opts.csv)
                last = time.monotonic()
    finally:
        bar.close()
        _note_columns(meta, rows)
        write_table(table, rows, meta, opts.csv)  # an interrupted sweep keeps what finished


def parse_points(text: str, n: int) -> set[int]:
    """ "0-3,17" -> {0, 1, 2, 3, 17}; each index must be a point of the plan (0..n-1)."""
    out: set[int] = set()
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise UsageError(f"--points '{text}': expected indices like 0-3,17") from None
        if not 0 <= a <= b < n:
            raise UsageError(f"--points '{text}': the plan has points 0..{n - 1}")
        out.update(range(a, b + 1))
    return out


def _resumed(table: Path, points: list[Point]) -> dict[str, dict[str, Any]]:
    rows, _ = read_table(table)
    planned = {p.point_id: p for p in points}
    foreign = [r for r in rows if r.get("point_id") not in planned]
    if foreign:
        raise UsageError(
            f"{table}: {len(foreign)} row(s) are not points of this spec (was it changed?); "
            f"use another --out"
        )
    done = {}
    for r in rows:
        if r.get("status") == "ok":
            r["point"] = planned[r["point_id"]].index
            done[r["point_id"]] = r
    return done


def _meta(spec: SweepSpec, criteria: tuple[Criterion, ...]) -> dict[str, Any]:
    factor = ["factor"] if spec.ofat or spec.ofat_seeds else []
    grid = [ax.name for ax in spec.grid] + (["terrain"] if spec.terrains else []) + factor
    random = [ax.name for ax in spec.random]
    ofat = [ax.name for ax in spec.ofat]
    return {
        "name": spec.name,
        "spec": str(spec.path),
        "scenario": spec.scenario,
        "seed": spec.seed,
        "grid": grid,
        "random": random,
        "one_at_a_time": ofat,
        "axes": [*grid, *random, *ofat, *(["sample"] if random else []), "replicate"],
        "apply": {ax.name: ax.apply for ax in (*spec.grid, *spec.random, *spec.ofat)},
        "criteria": [str(c) for c in criteria],
        "metrics": [],
        "figures": [],
    }


def _note_columns(meta: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    """Record which columns are metrics and figures (from the finished rows)."""
    known = set(meta["axes"]) | set(BOOKKEEPING) | set(LAST)
    metrics = dict.fromkeys(meta["metrics"])
    figures = dict.fromkeys(meta["figures"])
    for r in rows:
        for k in r:
            if k in known:
                continue
            (figures if k.startswith(FIGURES_PREFIX) else metrics)[k] = None
    meta["metrics"], meta["figures"] = list(metrics), list(figures)


def _cores() -> int:
    return os.cpu_count() or 1
