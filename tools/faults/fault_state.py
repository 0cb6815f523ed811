"""The run-time state of one fault: its random generator, the frames it touched, frozen values."""

from __future__ import annotations

from typing import Any

import numpy as np

from tools.faults.fault_spec import FaultSpec


class FaultState:
    """Run-time state of one fault: its generator, frames touched, frozen values."""

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.frames = 0
        self.frozen: dict[int, Any] = {}  # frame id -> frozen payload / counter
        self.done_once = False
        self.bitrate = 1_000_000  # of its bus (babble timing), set by `FaultInjector.install`
        self.delayed: set[tuple[int, int]] = set()  # (id, bus stamp ns) of frames a flood held
