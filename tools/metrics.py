"""Scenario metrics recomputed from a log, for `log report` and `log compare`.

The metrics are declared with their scenario in the one registry (`tools.scenarios.SCENARIOS`);
`lookup(name)` finds them by the ``scenario`` value of a log's ``run`` metadata. `register` adds
a metric function for a name that is not a scenario (a log made by another tool, a test's
synthetic log); a scenario's own metrics cannot be replaced. An unknown scenario gets the
generic report (durations and counts, from the summary alone).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from tools.errors import UsageError
from tools.logtools.series import LogSeries

MetricFn = Callable[[LogSeries, dict[str, str]], dict[str, Any]]

GENERIC_KEY_SIGNALS = ("/plant/truth.body_pose.2", "/plant/truth.distance_m")


@dataclass(frozen=True)
class ScenarioMetrics:
    """A metric function with the topics it reads and the signals worth a plot."""

    scenario: str
    fn: MetricFn
    topics: tuple[str, ...] | None  # None: every topic of the log
    key_signals: tuple[str, ...]


_OTHERS: dict[str, ScenarioMetrics] = {}


def _scenarios() -> dict:
    from tools.scenarios import SCENARIOS  # the scenarios import the log tools this module serves

    return SCENARIOS


def register(
    scenario_name: str,
    fn: MetricFn,
    *,
    topics: Sequence[str] | None = None,
    key_signals: Sequence[str] | None = None,
) -> None:
    """Register `fn` as the metrics of `scenario_name`, a name that is not a scenario
    (re-registering the same fn is a no-op; `key_signals` None keeps the registered ones)."""
    if not scenario_name or not callable(fn):
        raise UsageError(f"metrics.register({scenario_name!r}, ...): need a name and a function")
    if scenario_name in _scenarios():
        raise UsageError(f"scenario '{scenario_name}' declares its own metrics")
    old = _OTHERS.get(scenario_name)
    if old is not None and old.fn is not fn:
        raise UsageError(f"scenario '{scenario_name}' already has metrics ({old.fn.__qualname__})")
    if key_signals is None:
        key_signals = old.key_signals if old is not None else ()
    _OTHERS[scenario_name] = ScenarioMetrics(
        scenario_name, fn, None if topics is None else tuple(topics), tuple(key_signals))


def unregister(scenario_name: str) -> None:
    """Forget a registration (tests)."""
    _OTHERS.pop(scenario_name, None)


def lookup(scenario_name: str) -> ScenarioMetrics | None:
    """The metrics of `scenario_name`, or None (then: the generic report)."""
    s = _scenarios().get(scenario_name)
    if s is not None:
        return ScenarioMetrics(s.name, s.metrics, s.topics, s.key_signals)
    return _OTHERS.get(scenario_name)


def registered() -> list[str]:
    return sorted({*_scenarios(), *_OTHERS})
