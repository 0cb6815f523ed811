"""The firmware's branch of the error tree (every class also inherits a builtin)."""

from hal.errors import WheellegError


class FirmwareError(WheellegError):
    """Root of every error the firmware raises on purpose."""


class KinematicsError(FirmwareError, ArithmeticError):
    """Kinematics failed: forward kinematics did not converge, or a pose is out of reach."""
