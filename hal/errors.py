"""The error tree shared by every wheelleg package.

`WheellegError` is the root; the CLI turns any of them into one line and a non-zero exit.
Subclasses also inherit the matching builtin so callers can catch either.
"""


class WheellegError(Exception):
    """Root of every error wheelleg raises on purpose (bad input, failed checks)."""


class ConfigError(WheellegError, ValueError):
    """A parameter file or override is missing, malformed or out of range (names the key)."""


class ProtocolError(WheellegError, ValueError):
    """The DBC or a frame does not match what the protocol promises."""


class BusError(WheellegError, OSError):
    """A CAN bus could not be opened, or failed while in use (error frames, bus-off)."""
