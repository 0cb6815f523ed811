"""Fixtures of the firmware tests."""

import pytest

from tests.firmware.app_harness import close_all


@pytest.fixture(autouse=True)
def _close_harnesses():
    """The fake-bus harnesses a test built are shut after it."""
    yield
    close_all()
