"""One point of a sweep, on a Dask worker: the `wheelleg run` path, and its row of the table.

The run's metrics are split as its log's `/run/summary` splits them: the scenario's metrics
(deterministic, compared bit for bit) and the run's wall-clock figures (`run.*` columns). A run
that raises becomes a failed row with its error line; nothing escapes to Dask but a lost worker.
"""

from __future__ import annotations

import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hal.errors import WheellegError
from tools.lockstep_runner import RunRequest, RunResult, run_scenario
from tools.logtools.reader import open_log
from tools.logtools.report import SUMMARY_TOPIC
from tools.sweep.plan import Point

FIGURES_PREFIX = "run."  # wall-clock figures of a run, as docs/scenarios.md names them


def run_point(
    point: Point,
    keep_logs: str | None = None,
    runner: Callable[[RunRequest], RunResult] = run_scenario,
) -> dict[str, Any]:
    """Run `point` through `runner`; return its table row (status ok, or failed + error line)."""
    row = base_row(point)
    t0 = time.perf_counter()
    try:
        if keep_logs is not None:
            log = Path(keep_logs) / f"point{point.index:05d}-{point.point_id}.mcap"
            res = runner(point.request(log))
            metrics, figures = _split(res)
            row["log"] = str(log)
        else:
            with tempfile.TemporaryDirectory(prefix="wheelleg-sweep-") as d:
                res = runner(point.request(Path(d) / "point.mcap"))
                metrics, figures = _split(res)
    except Exception as e:  # a crashed run is a result of the sweep, never its end
        row.update(status="failed", error=error_line(e), wall_s=time.perf_counter() - t0)
        return row
    row.update(status="ok", error=None, wall_s=time.perf_counter() - t0)
    row["final_mode"] = _final_mode(res, figures)
    row["final_reason"] = res.final_reason or None  # why the firmware stopped the mission
    row.update(flatten(metrics))
    row.update(flatten(figures, FIGURES_PREFIX))
    return row


def base_row(point: Point) -> dict[str, Any]:
    """The columns a point has whether or not its run finished."""
    return {
        "point": point.index,
        "point_id": point.point_id,
        **point.axes,
        "seed": point.seed,
        "command": point.command(),
    }


def error_line(e: BaseException) -> str:
    """One line: the error, and for a bug (not a wheelleg input error) where it was raised."""
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    if isinstance(e, WheellegError):
        return text or type(e).__name__
    where = ""
    tb = traceback.extract_tb(e.__traceback__)
    if tb:
        last = tb[-1]
        where = f" ({Path(last.filename).name}:{last.lineno} in {last.name})"
    return f"{type(e).__name__}: {text}{where}"


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts to dotted scalar columns; lists become their JSON-like text."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        elif isinstance(v, list | tuple):
            out[f"{prefix}{k}"] = str(list(v))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _split(res: RunResult) -> tuple[dict[str, Any], dict[str, Any]]:
    """(scenario metrics, run figures), split by the log's own summary record."""
    with open_log(res.log_path) as log:
        summaries = [m for _, _, m in log.decoded([SUMMARY_TOPIC])]
    figure_keys = set(summaries[-1].get("run", {})) if summaries else set()
    metrics = {k: v for k, v in res.metrics.items() if k not in figure_keys}
    figures = {k: v for k, v in res.metrics.items() if k in figure_keys}
    return metrics, figures


def _final_mode(res: RunResult, figures: dict[str, Any]) -> str | None:
    return res.final_mode or figures.get("final_mode")
