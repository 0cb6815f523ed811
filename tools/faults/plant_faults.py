"""Plant-side faults: the plant as its CAN devices see it (a jammed strut, a biased or dead load
cell), through the plant's public command/sample calls only."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from plant.actuator import MODE_BRAKE
from tools.faults.fault_state import FaultState
from tools.faults.frame_ids import FrameIds

PLANT_KINDS = ("strut_jam", "loadcell_bias", "loadcell_dead")


class FaultyPlant:
    """The plant as its CAN devices see it: jammed struts, biased or dead load cells. A jammed
    strut gets BRAKE (the brake is the lock) for every command in its window; a load cell reads
    `bias_n` too much, or a constant `value_n` (N)."""

    def __init__(self, plant: Any, states: Sequence[FaultState], ids: FrameIds) -> None:
        self._plant = plant
        self._states = tuple(s for s in states if s.spec.kind in PLANT_KINDS)
        self._ids = ids

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def command_strut(self, leg: int, strut: int, force_n: float, mode: int,
                      t_apply_ns: int) -> None:
        f, m = self._command(leg, strut, force_n, mode, t_apply_ns)
        self._plant.command_strut(leg, strut, f, m, t_apply_ns)

    def sample_struts(self, leg: int):
        lengths, vel, forces = self._plant.sample_struts(leg)
        return lengths, vel, self._forces(leg, forces, self._plant.t_ns)

    def _command(self, leg: int, strut: int, force: float, mode: int, t: int):
        for st in self._states:
            s = st.spec
            if s.kind == "strut_jam" and s.active(t) and self._ids.leg_strut(s) == (leg, strut):
                st.frames += 1
                return 0.0, MODE_BRAKE
        return force, mode

    def _forces(self, leg: int, forces: np.ndarray, t: int) -> np.ndarray:
        out = forces
        for st in self._states:
            s = st.spec
            if s.kind not in ("loadcell_bias", "loadcell_dead") or not s.active(t):
                continue
            lg, strut = self._ids.leg_strut(s)
            if lg != leg:
                continue
            if out is forces:
                out = np.array(forces, dtype=float)
            out[strut] = (out[strut] + s.opt("bias_n") if s.kind == "loadcell_bias"
                          else s.opt("value_n"))
            st.frames += 1
        return out
