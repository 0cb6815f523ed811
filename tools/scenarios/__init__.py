"""The scenarios `wheelleg run` knows: the paper's single-leg rig tests and the speed-bump run.

Each scenario is a `Scenario` (tools/scenarios/base.py) registered here by name; its option
defaults live in `tools/scenarios/scenarios.toml` and are overridden with `--set scenario.KEY=V`.
Importing this package also registers each scenario's metrics with `tools.metrics`, so
`wheelleg log report` recomputes them from a log alone.
"""

from __future__ import annotations

from tools.errors import UsageError
from tools.scenarios.base import Scenario
from tools.scenarios.leg import LEG_SCENARIOS

SCENARIOS: dict[str, Scenario] = {s.name: s for s in LEG_SCENARIOS}

try:  # the whole-robot scenario arrives with its own module
    from tools.scenarios.speed_bumps import SPEED_BUMPS

    SCENARIOS[SPEED_BUMPS.name] = SPEED_BUMPS
except ImportError:  # pragma: no cover - only while the module does not exist
    pass

DEFAULT_SCENARIO = "speed-bumps" if "speed-bumps" in SCENARIOS else "leg-step"


def get_scenario(name: str) -> Scenario:
    """The scenario called `name`; an unknown name is one clear line listing the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise UsageError(
            f"unknown scenario '{name}' (known: {', '.join(sorted(SCENARIOS))})"
        ) from None
