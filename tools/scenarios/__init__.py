"""The scenarios: the one registry, by name, of what `run`, `deploy`, `log report` and sweeps know.

Each scenario is a `Scenario` (tools/scenarios/base.py) declaring its set-up builder and its
metrics together; its option defaults live in `tools/scenarios/scenarios.toml` and are
overridden with `--set scenario.KEY=V`. `wheelleg log report` recomputes a log's metrics from
this registry (by the `scenario` value of the log's `run` metadata).
"""

from __future__ import annotations

from tools.errors import UsageError
from tools.scenarios.base import Scenario
from tools.scenarios.leg import LEG_SCENARIOS
from tools.scenarios.speed_bumps import SPEED_BUMPS

SCENARIOS: dict[str, Scenario] = {s.name: s for s in (*LEG_SCENARIOS, SPEED_BUMPS)}
DEFAULT_SCENARIO = "speed-bumps"


def get_scenario(name: str) -> Scenario:
    """The scenario called `name`; an unknown name is one clear line listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UsageError(
            f"unknown scenario '{name}' (known: {', '.join(sorted(SCENARIOS))})"
        ) from None
