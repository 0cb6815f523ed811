"""Errors raised by the tools (CLI input, log files). All derive from `hal.errors.WheellegError`."""

from hal.errors import WheellegError


class UsageError(WheellegError, ValueError):
    """A command-line argument is wrong (unknown scenario, bad option value)."""


class LogFileError(WheellegError, OSError):
    """A log file is missing, empty, truncated or not MCAP."""
