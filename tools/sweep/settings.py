"""The sweep engine's and report's settings: tools/sweep/sweep.toml, validated at load."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from tools.settings_file import load_settings, setting

SWEEP_TOML = Path(__file__).with_name("sweep.toml")


@dataclass(frozen=True)
class Settings:
    allowed_failures: int = setting("engine.allowed_failures", min=1)
    retries: int = setting("engine.retries", min=0)
    threads_per_worker: int = setting("engine.threads_per_worker", min=1)
    flush_interval_s: float = setting("table.flush_interval_s", "s", positive=True)
    dpi: int = setting("report.dpi", min=30)
    jitter: float = setting("report.jitter", nonneg=True, max=0.5)
    max_columns: int = setting("report.max_columns", min=1)


@cache
def settings() -> Settings:
    """Read and validate sweep.toml once per process."""
    return load_settings(Settings, SWEEP_TOML)
