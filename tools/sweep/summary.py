"""The end-of-sweep summary: per metric the median, p5/p95 and the worst point with its command.

"Worst" follows the pass criterion on that metric when there is one (`x < 1.2`: the largest is
worst); otherwise it is the value of largest magnitude (the scenarios' metrics are errors,
excursions and times, signed minima negative).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tools.sweep.criteria import Criterion


@dataclass(frozen=True)
class MetricSummary:
    metric: str
    n: int
    median: float
    p5: float
    p95: float
    worst: float
    worst_point: int
    worst_command: str


def finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def summarize(
    rows: Sequence[dict[str, Any]], metrics: Sequence[str], criteria: Sequence[Criterion] = ()
) -> list[MetricSummary]:
    """One summary per metric that has a finite value in at least one finished point."""
    ok = [r for r in rows if r.get("status") == "ok"]
    direction = {c.metric: c.higher_is_worse for c in criteria if c.higher_is_worse is not None}
    out = []
    for m in metrics:
        pts = [r for r in ok if finite(r.get(m))]
        if not pts:
            continue
        x = np.array([float(r[m]) for r in pts])
        med = float(np.median(x))
        if m in direction:
            k = int(np.argmax(x) if direction[m] else np.argmin(x))
        else:
            k = int(np.argmax(np.abs(x)))
        out.append(
            MetricSummary(
                m, len(pts), med, float(np.percentile(x, 5)), float(np.percentile(x, 95)),
                float(x[k]), int(pts[k]["point"]), str(pts[k]["command"]),
            )
        )
    return out


def format_summary(summaries: Sequence[MetricSummary]) -> list[str]:
    """Printable lines: a row per metric, then each worst point's command once."""
    if not summaries:
        return ["no finite metric in any finished point"]
    w = max(len(s.metric) for s in summaries)
    lines = [f"{'metric':{w}s}  {'n':>4s}  {'median':>10s}  {'p5':>10s}  {'p95':>10s}  worst"]
    for s in summaries:
        lines.append(
            f"{s.metric:{w}s}  {s.n:4d}  {s.median:10.4g}  {s.p5:10.4g}  {s.p95:10.4g}  "
            f"{s.worst:.4g} (point {s.worst_point})"
        )
    commands = {s.worst_point: s.worst_command for s in summaries}
    lines.append("worst points, each alone:")
    lines += [f"  point {p}: {c}" for p, c in sorted(commands.items())]
    return lines
