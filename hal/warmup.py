"""Load (or, on a fresh installation, compile) the HAL's kernels before the first poll.

The receive kernels (`hal/rx_kernels.py`), the command batch (`hal/tx.py`) and the frame batch
encoder (`hal/batch_codec.py`) load at the construction of their first user; `warm_up`
constructs one of each on the packaged protocol and configuration, so a process can load (or a
compile worker can compile) them ahead of the run.
"""

from __future__ import annotations

import numpy as np

from hal import batch_codec
from hal.codec import load_protocol
from hal.hal_config import load_hal_config
from hal.jit import registries_without_scipy
from hal.rx import LegBusRx, LegReadings
from hal.tx import Actuator

_PERIOD_NS = 3_000_000  # any positive period: the kernels' types do not depend on it


def warm_up() -> None:
    """Construct a leg receiver, the legs' readings over it and a leg transmitter (each warms
    its kernels once a process)."""
    with registries_without_scipy():
        protocol = load_protocol()
        readings = np.zeros((1, 3, len(protocol.cylinders)))
        rx = LegBusRx(protocol, load_hal_config(), _PERIOD_NS, readings=readings[0])
        LegReadings([rx], readings)
        Actuator(protocol)
        batch_codec.warm_up()
