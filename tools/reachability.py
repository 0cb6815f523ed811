"""Whether a pose or a set of strut lengths is one the leg can take: the stroke and the workspace.

The stroke is the true strut's (plant/robot.toml `[strut] min_length_m`/`max_length_m`); the
workspace is the controller's pose limits in frame A (firmware/params.toml `[mpc] y_min`/`y_max`,
which the MPC keeps softly). `wheelleg ik` and `fk` refuse what is outside the stroke, and say
when a pose is outside the workspace.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")


@dataclass(frozen=True)
class Reach:
    """Stroke (m) and workspace (m, rad, frame A) of a leg."""

    min_length_m: float
    max_length_m: float
    y_min: tuple[float, ...]
    y_max: tuple[float, ...]

    def stroke_problems(self, lengths_m: Sequence[float]) -> list[str]:
        """One phrase per strut length outside the stroke (empty: all within)."""
        lo, hi = self.min_length_m, self.max_length_m
        return [f"L{i + 1} = {v:.4g} m" for i, v in enumerate(lengths_m) if not lo <= v <= hi]

    @property
    def stroke_text(self) -> str:
        return f"plant/robot.toml's stroke {self.min_length_m:.3f}..{self.max_length_m:.3f} m"

    def workspace_problems(self, pose: Sequence[float]) -> list[str]:
        """One phrase per pose coordinate outside the controller's workspace."""
        return [
            f"{a} = {v:.4g} {u} not in [{lo:g}, {hi:g}]"
            for a, u, v, lo, hi in zip(POSE_AXES, POSE_UNITS, pose, self.y_min, self.y_max,
                                       strict=True)
            if not lo <= v <= hi
        ]


def leg_reach(firmware_params, robot_params) -> Reach:
    """The reach of a leg from the firmware's parameters and the true robot."""
    mpc = firmware_params.controllers.mpc
    st = robot_params.strut
    return Reach(st.min_length_m, st.max_length_m, tuple(mpc.y_min), tuple(mpc.y_max))


def finite_all(values: Sequence[float]) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))
