"""Pass criteria: `METRIC OP NUMBER` (OP one of < <= > >= == !=), parsed without eval.

A point passes when its run finished (status ok), the firmware did not stop its mission (a
terminal mode, FAULT or SAFE, or a `final_reason`: degraded to braked struts — what makes
`wheelleg run` exit 1) and every criterion holds; a missing or NaN metric fails its criterion.
The pass fraction is over every point of the table.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from firmware.modes import Mode
from tools.errors import UsageError

OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "==": operator.eq,
    "!=": operator.ne,
    "<": operator.lt,
    ">": operator.gt,
}
# the firmware's terminal modes as the table spells them
TERMINAL_MODES = tuple(m.value for m in Mode if m.is_terminal)


@dataclass(frozen=True)
class Criterion:
    """``METRIC OP NUMBER``: a point passes when its metric compares so (a NaN never does)."""

    metric: str
    op: str
    threshold: float

    def holds(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            return False
        return OPS[self.op](float(value), self.threshold)

    @property
    def higher_is_worse(self) -> bool | None:
        """The metric's bad direction as the criterion implies it (None for == and !=)."""
        return {"<": True, "<=": True, ">": False, ">=": False}.get(self.op)

    def __str__(self) -> str:
        return f"{self.metric} {self.op} {self.threshold:g}"


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_RE = re.compile(rf"^\s*([A-Za-z_][\w.]*)\s*(<=|>=|==|!=|<|>)\s*({_NUMBER})\s*$")


def parse_criterion(text: str, known: Sequence[str] | None = None) -> Criterion:
    """`"pitch_p2p_deg < 1.2"` -> Criterion; anything else is one UsageError line."""
    m = _RE.match(text)
    if not m:
        raise UsageError(
            f"--pass '{text}': expected METRIC OP NUMBER with OP one of < <= > >= == !="
        )
    metric, op, num = m.groups()
    if known is not None and metric not in known:
        raise UsageError(f"--pass '{text}': no metric '{metric}' in the results")
    return Criterion(metric, op, float(num))


def passes(row: dict[str, Any], criteria: Sequence[Criterion]) -> bool:
    if row.get("status") != "ok" or row.get("final_mode") in TERMINAL_MODES:
        return False
    if row.get("final_reason"):  # the mission was stopped (degraded), whatever the metrics say
        return False
    return all(c.holds(row.get(c.metric)) for c in criteria)


def misses(row: dict[str, Any], criteria: Sequence[Criterion]) -> list[str]:
    """Why a point does not pass: its error, its stopped mission, each criterion it misses."""
    if row.get("status") != "ok":
        return [f"failed: {row.get('error')}"]
    out = []
    if row.get("final_mode") in TERMINAL_MODES or row.get("final_reason"):
        out.append(f"{row.get('final_mode')}: {row.get('final_reason') or '-'}")
    for c in criteria:
        if not c.holds(row.get(c.metric)):
            v = row.get(c.metric)
            out.append(f"{c.metric} = {v:.4g}" if isinstance(v, float) else f"{c.metric} = {v}")
    return out


def pass_fraction(rows: Sequence[dict[str, Any]], criteria: Sequence[Criterion]) -> float:
    if not rows:
        return math.nan
    return sum(passes(r, criteria) for r in rows) / len(rows)
