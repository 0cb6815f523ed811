"""Shared fixtures for the plant tests: parameters with selected effects switched off."""

from __future__ import annotations

import pytest

from plant.params import RobotParams, load_robot

NO_FRICTION = (
    "actuator.static_friction_coeff=0.0",
    "actuator.dynamic_friction_coeff=0.0",
    "actuator.friction_floor_n=0.0",
)


@pytest.fixture(scope="session")
def params() -> RobotParams:
    return load_robot()


@pytest.fixture(scope="session")
def frictionless() -> RobotParams:
    """No strut friction, no pretension, instantaneous current loop: exact force sources."""
    return load_robot(
        overrides=(*NO_FRICTION, "actuator.pretension_n=0.0", "actuator.current_loop_tau_s=0.0")
    )
