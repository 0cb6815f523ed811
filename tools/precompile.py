"""Every compiled kernel loaded before a run, compiled side by side on a fresh installation.

A run dispatches kernels of the firmware (`firmware/kernels/`), the HAL and the plant; each
package has warm-ups that call its kernels with the run's types (`hal.jit`, why). `load_kernels`
runs them all through `hal.jit.load_or_compile`: on a warm cache they load (the cost the run's
own first calls would pay anyway), on a cold one they compile in two lanes at once, this
process and one forked child, each filling numba's cache.

The lanes are balanced by the warm-ups' measured cold compile times (CPU s, one process on the
2-core reference machine, in lane order, a kernel shared with an earlier warm-up counted there):
the plant (12.5), the estimator (8.4) and the recorder's frame records (4.5) here; the
firmware's leg model (8.6), QP kernels (5.3), the fused leg path (6.5; it calls the model's and
the QP's kernels, so it shares their lane) and the HAL (5.0) in the child. The child is forked
from this process after its imports (`hal.jit`), so each lane costs its compiles and little
else: measured cold, this process 23.8-25.0 CPU s, the child 24.0-25.5.
"""

from __future__ import annotations

import sys

from hal.jit import load_or_compile

LANES = (
    ("plant.warmup:warm_up", "firmware.kernels.warmup:warm_up_estimator",
     "tools.frame_records:warm_up"),
    ("firmware.kernels.warmup:warm_up_model", "firmware.kernels.warmup:warm_up_qp",
     "firmware.kernels.warmup:warm_up_control", "hal.warmup:warm_up"),
)
"""The warm-ups ("module:function") in compile lanes: the first in this process."""


def load_kernels() -> list[str]:
    """Load every kernel of a run (compile the missing ones first); returns the cold warm-ups."""
    return load_or_compile(LANES, on_cold=_tell)


def _tell(n_cold: int, n_proc: int) -> None:
    print(f"wheelleg: compiling the numeric kernels for this installation ({n_cold} groups in "
          f"{n_proc} processes; once, then cached next to the sources)", file=sys.stderr,
          flush=True)
