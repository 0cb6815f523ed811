"""Scenario metrics recomputed from a log: a registry the scenarios fill, `log report` reads.

A scenario registers ``fn(series: LogSeries, meta: dict[str, str]) -> dict`` under its name (the
``scenario`` value of the log's ``run`` metadata), the topics `fn` needs (only those are decoded)
and its key signals (``topic.field[.index]``, plotted into the report's PNG)::

    metrics.register("speed_bump", bump_metrics, topics=["/plant/truth"],
                     key_signals=["/plant/truth.body_pose.2"])

A scenario module registers at import; `PLUGIN_MODULES` lists the modules `report`/`compare` import
first so that their registrations exist in a fresh process. An unknown scenario gets the
generic report (durations and counts, from the summary alone).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from tools.errors import UsageError
from tools.logtools.series import LogSeries

MetricFn = Callable[[LogSeries, dict[str, str]], dict[str, Any]]

PLUGIN_MODULES: list[str] = ["tools.scenarios"]  # importing it registers every scenario's metrics


@dataclass(frozen=True)
class ScenarioMetrics:
    """A registered metric function with the topics it reads and the signals worth a plot."""

    scenario: str
    fn: MetricFn
    topics: tuple[str, ...] | None  # None: every topic of the log
    key_signals: tuple[str, ...]


_REGISTRY: dict[str, ScenarioMetrics] = {}
KEY_SIGNALS: dict[str, list[str]] = {}
GENERIC_KEY_SIGNALS = ("/plant/truth.body_pose.2", "/plant/truth.distance_m")
_loaded = False


def register(
    scenario_name: str,
    fn: MetricFn,
    *,
    topics: Sequence[str] | None = None,
    key_signals: Sequence[str] | None = None,
) -> None:
    """Register `fn` as the metrics of `scenario_name` (re-registering the same fn is a no-op).

    `key_signals` defaults to what `KEY_SIGNALS[scenario_name]` already holds.
    """
    if not scenario_name or not callable(fn):
        raise UsageError(f"metrics.register({scenario_name!r}, ...): need a name and a function")
    old = _REGISTRY.get(scenario_name)
    if old is not None and old.fn is not fn:
        raise UsageError(f"scenario '{scenario_name}' already has metrics ({old.fn.__qualname__})")
    signals = list(key_signals) if key_signals is not None else KEY_SIGNALS.get(scenario_name, [])
    KEY_SIGNALS[scenario_name] = signals
    _REGISTRY[scenario_name] = ScenarioMetrics(
        scenario_name, fn, None if topics is None else tuple(topics), tuple(signals)
    )


def unregister(scenario_name: str) -> None:
    """Forget a registration (tests)."""
    _REGISTRY.pop(scenario_name, None)
    KEY_SIGNALS.pop(scenario_name, None)


def load_plugins() -> None:
    """Import `PLUGIN_MODULES` once (their import registers their metrics)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for name in PLUGIN_MODULES:
        importlib.import_module(name)


def lookup(scenario_name: str) -> ScenarioMetrics | None:
    """The registration for `scenario_name`, or None (then: the generic report)."""
    load_plugins()
    return _REGISTRY.get(scenario_name)


def registered() -> list[str]:
    load_plugins()
    return sorted(_REGISTRY)
