"""The results table of a sweep: one row per point, Parquet (pyarrow), optionally also CSV.

Columns: the bookkeeping (`point`, `point_id`, `status`, `error`, `final_mode`, `final_reason`,
`wall_s`, `seed`, `command`, `log`), every axis value, every scenario metric, and the run's
wall-clock figures as `run.*`. The Parquet schema's metadata (`wheelleg.sweep`) names the sweep
and which columns are grid axes, random axes and metrics, and the pass criteria, so the report
needs nothing else.
Every write goes to a temporary file renamed over the table: a killed sweep leaves a readable one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tools.atomic_file import atomic_output
from tools.errors import UsageError

META_KEY = b"wheelleg.sweep"
FIRST = ("point", "point_id", "status", "error", "final_mode", "final_reason", "wall_s", "seed")
LAST = ("command", "log")


def columns(rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[str]:
    """Column order: bookkeeping, axes, metrics, figures, command and log."""
    seen: dict[str, None] = dict.fromkeys(FIRST)
    seen.update(dict.fromkeys(meta.get("axes", [])))
    for r in rows:
        seen.update(dict.fromkeys(k for k in r if k not in LAST))
    seen.update(dict.fromkeys(LAST))
    return list(seen)


def write_table(path: Path, rows: list[dict[str, Any]], meta: dict[str, Any], csv: bool) -> None:
    """Write the rows (sorted by point) as Parquet at `path` (and CSV next to it)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["point"])
    cols = columns(rows, meta)
    arrays = {c: _array(pa, [r.get(c) for r in rows]) for c in cols}
    table = pa.table(arrays).replace_schema_metadata({META_KEY: json.dumps(meta).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, error=UsageError) as fh:
        pq.write_table(table, fh)
    if csv:
        import pyarrow.csv as pcsv

        with atomic_output(path.with_suffix(".csv"), error=UsageError) as fh:
            pcsv.write_csv(table, fh)


def read_table(path: str | Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(rows, metadata) of a results table; a missing or foreign file is one UsageError line."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such results table")
    try:
        table = pq.read_table(p)
    except (pa.ArrowException, OSError) as e:
        raise UsageError(f"{p}: not a Parquet results table: {e}") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise UsageError(f"{p}: not a wheelleg sweep table (no '{META_KEY.decode()}' metadata)")
    return table.to_pylist(), json.loads(raw)


def _array(pa, values: list[Any]):
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds in one column: keep them as text
        return pa.array([None if v is None else str(v) for v in values], pa.string())
