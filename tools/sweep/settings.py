"""The sweep engine's and report's settings: tools/sweep/sweep.toml, validated at load."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from hal.config import Table, load_toml

SWEEP_TOML = Path(__file__).with_name("sweep.toml")


@dataclass(frozen=True)
class Settings:
    allowed_failures: int
    retries: int
    threads_per_worker: int
    flush_interval_s: float
    dpi: int
    jitter: float
    max_columns: int


@cache
def settings() -> Settings:
    """Read and validate sweep.toml once per process."""
    t = Table(load_toml(SWEEP_TOML), SWEEP_TOML.name)
    eng, tab, rep = t.table("engine"), t.table("table"), t.table("report")
    out = Settings(
        allowed_failures=eng.int("allowed_failures", min=1),
        retries=eng.int("retries", min=0),
        threads_per_worker=eng.int("threads_per_worker", min=1),
        flush_interval_s=tab.float("flush_interval_s", "s", positive=True),
        dpi=rep.int("dpi", min=30),
        jitter=rep.float("jitter", "-", nonneg=True, max=0.5),
        max_columns=rep.int("max_columns", min=1),
    )
    for sub in (eng, tab, rep, t):
        sub.done()
    return out
