"""What a scenario is: a plant set-up, a timing profile, per-leg missions and metrics.

A scenario never touches the firmware's internals: it hands the firmware a mission (reference
and loop choice per leg, the enable time) and the plant its terrain and drive speed, and it
computes its metrics from the logged topics only (so `wheelleg log report` can redo them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.config import Table, apply_overrides, load_toml
from tools.logtools.series import LogSeries

SCENARIOS_TOML = Path(__file__).with_name("scenarios.toml")


@dataclass(frozen=True)
class Setup:
    """Everything the runner needs to build one run of a scenario."""

    plant: str  # "rig" | "robot"
    profile: str  # tools/profiles.toml
    duration_s: float
    enable_at_s: float
    missions: tuple[Any, ...]  # firmware.app.LegMission per leg
    firmware_overrides: tuple[str, ...] = ()
    terrain: str = "flat"
    drive_speed_mps: float = 0.0
    drive_start_s: float = 0.0
    context: dict[str, Any] = field(default_factory=dict)  # extra figures for the log's metadata


@dataclass(frozen=True)
class Scenario:
    """A named scenario: `build(options, context) -> Setup`, `metrics(series, meta) -> dict`."""

    name: str
    build: Callable[[Table, dict[str, Any]], Setup]
    metrics: Callable[[LogSeries, dict[str, str]], dict[str, Any]]
    topics: tuple[str, ...]
    key_signals: tuple[str, ...]
    headline: tuple[str, ...] = field(default=())  # metric keys printed first in the summary
    plant: str = "rig"  # "rig" | "robot": what the scenario runs on

    @property
    def profile(self) -> str:
        """The scenario's timing profile (its `profile` option, before overrides)."""
        return str(load_toml(SCENARIOS_TOML)[self.name]["profile"])

    @property
    def deployable(self) -> bool:
        """Whether `wheelleg deploy` runs it: a single-leg mission at the hardware period."""
        return self.plant == "rig" and self.profile == "hardware"

    @property
    def summary(self) -> str:
        return str(load_toml(SCENARIOS_TOML)[self.name].get("summary", ""))

    def options_doc(self, overrides: Sequence[str] = ()) -> dict[str, Any]:
        """The scenario's option table after `KEY=VALUE` overrides (keys without `scenario.`)."""
        doc = load_toml(SCENARIOS_TOML)[self.name]
        return apply_overrides(doc, overrides, f"scenario '{self.name}'")

    def options(self, overrides: Sequence[str] = ()) -> Table:
        return Table(self.options_doc(overrides), f"scenario '{self.name}'")
