"""`wheelleg reproduce`: every scenario the paper reports, one table, and the paper's figures.

Runs (on the Dask sweep engine, all cores) Table 2's Nc and Np sweeps, the 2 Hz sine, Table 3's
three frequencies for MPC and PI, the Bezier swing for MPC and PI and the speed bumps with
adaptive and constant impedance (plus the passive baseline), then prints one row per paper
figure: the paper's value, ours, and whether ours is at least as good. Where the paper's figure
is physically impossible (Table 2's rise times below the force-limited minimum) the row says so
and ours is judged against physics instead. PNGs matching Figs. 4-8 and 10-12 go into DIR.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.config import Table, load_toml
from tools.errors import UsageError
from tools.lockstep_runner import RunRequest, run_scenario
from tools.sweep.engine import run_all

REPRODUCE_TOML = Path(__file__).with_name("reproduce.toml")
JUDGES = ("abs_le", "le", "le2", "lt5", "ratio_le2", "info")


@dataclass(frozen=True)
class Job:
    """One run of the set: a key, the scenario, its overrides, the controller."""

    key: str
    scenario: str
    overrides: tuple[str, ...] = ()
    controller: str = "mpc"
    duration_s: float | None = None


@dataclass(frozen=True)
class Row:
    """One paper figure: its value, which run's metric is ours, how to judge (reproduce.toml)."""

    figure: str
    quantity: str
    paper: float | None
    job: str
    metric: str
    judge: str
    unit: str = ""
    note: str = ""

    def ours(self, results: dict[str, dict]) -> float | None:
        v = results.get(self.job, {}).get(self.metric)
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


def _entries(kind: str, path: Path) -> list[Table]:
    doc = load_toml(path)
    items = doc.get(kind, [])
    return [Table(item, str(path), f"{kind}[{i}]") for i, item in enumerate(items)]


def jobs(quick: bool, path: Path = REPRODUCE_TOML) -> list[Job]:
    """The run set; `quick` shortens the runs (same scenarios, fewer seconds)."""
    out = []
    for t in _entries("job", path):
        key, scen = t.str("key"), t.str("scenario")
        over, ctrl = t.strs("overrides"), t.str("controller", choices=("mpc", "pi"))
        quick_s = t.float("quick_duration_s", "s", positive=True) if t.has("quick_duration_s") \
            else None
        t.done()
        out.append(Job(key, scen, over, ctrl, quick_s if quick else None))
    return out


def rows(path: Path = REPRODUCE_TOML) -> list[Row]:
    """Every figure the paper reports, in the paper's order."""
    keys = {j.key for j in jobs(False, path)}
    out = []
    for t in _entries("row", path):
        paper = t.float("paper", "-") if t.has("paper") else None
        row = Row(t.str("figure"), t.str("quantity"), paper, t.str("job"), t.str("metric"),
                  t.str("judge", choices=JUDGES), t.str("unit"), t.str("note", default=""))
        if row.job not in keys:
            raise t.error("job", f"is not a [[job]] key (got '{row.job}')")
        t.done()
        out.append(row)
    return out


def judge(row: Row, ours: float | None) -> str:
    if ours is None:
        return "no data"
    if row.judge == "info":
        return "-"
    ok = {
        "abs_le": lambda: abs(ours) <= abs(row.paper),
        "le": lambda: ours <= row.paper,
        "le2": lambda: ours <= 2.0,
        "lt5": lambda: ours < 5.0,
        "ratio_le2": lambda: ours <= 2.0,
    }[row.judge]()
    return "yes" if ok else "no"


def _run_one(job: Job, out_dir: str) -> tuple[str, dict, str]:
    log = Path(out_dir) / f"{job.key}.mcap"
    res = run_scenario(
        RunRequest(
            scenario=job.scenario,
            controller=job.controller,
            overrides=job.overrides,
            duration_s=job.duration_s,
            out=log,
        )
    )
    return job.key, res.metrics, str(log)


@dataclass
class Reproduction:
    results: dict[str, dict] = field(default_factory=dict)
    logs: dict[str, str] = field(default_factory=dict)
    table: list[dict[str, Any]] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)


def reproduce(
    out_dir: Path,
    quick: bool,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Reproduction:
    """Run the set, build the table, draw the figures."""
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1 (got {workers})")
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"-o {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"-o {out_dir}: cannot create folder: {e.strerror}") from None
    rep = Reproduction()
    todo = jobs(quick)
    n = workers or max(1, min(len(todo), os.cpu_count() or 1))
    # the longest runs first, so the pool stays busy to the end
    todo.sort(key=lambda j: j.scenario != "speed-bumps")
    done = run_all(
        _run_one, todo, str(out_dir), workers=n,
        on_done=(lambda i: progress(todo[i].key)) if progress else None,
    )
    for key, metrics, log in done:
        rep.results[key] = metrics
        rep.logs[key] = log
    for row in rows():
        ours = row.ours(rep.results)
        rep.table.append(
            {
                "figure": row.figure,
                "quantity": row.quantity,
                "unit": row.unit,
                "paper": row.paper,
                "ours": ours,
                "at_least_as_good": judge(row, ours),
                "note": row.note,
            }
        )
    from tools.reproduce_figures import draw_figures

    rep.figures = [str(p) for p in draw_figures(rep.logs, out_dir)]
    return rep
