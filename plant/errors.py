"""Errors raised on purpose by the plant; each also inherits the matching builtin."""

from __future__ import annotations

from hal.errors import WheellegError


class PlantError(WheellegError):
    """Root of the plant's errors."""


class TerrainError(PlantError, ValueError):
    """A terrain spec or CSV file is malformed; the message names the file, row and problem."""


class CommandError(PlantError, ValueError):
    """A call into the plant broke its contract (bad leg/strut index, mode, time not on the substep
    grid).
    """
