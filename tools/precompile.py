"""Every compiled kernel loaded before a run, compiled side by side on a fresh installation.

A run dispatches kernels of the firmware (`firmware/kernels/`), the HAL and the plant; each
package has warm-ups that call its kernels with the run's types (`hal.jit`, why). `load_kernels`
runs them all through `hal.jit.load_or_compile`: on a warm cache they load (the cost the run's
own first calls would pay anyway), on a cold one they compile in two lanes at once, this
process and one child, each filling numba's cache.

The lanes are balanced by the warm-ups' measured cold compile times (CPU s, each alone in a
fresh process on the 2-core reference machine): the plant (12.7), the HAL (3.4), the estimator
(6.7) and the recorder's frame records here, the firmware's leg model (7.9), QP kernels (5.7)
and the fused leg path (about 6; it calls the model's and the QP's kernels, so it shares their
lane) in the child. Each process also pays numba's own first compile (its registries and the
message of a failed slice assignment, about 3 s), so two lanes is the split for two cores.
"""

from __future__ import annotations

import sys

from hal.jit import load_or_compile

LANES = (
    ("plant.warmup:warm_up", "hal.warmup:warm_up", "firmware.kernels.warmup:warm_up_estimator",
     "tools.frame_records:warm_up"),
    ("firmware.kernels.warmup:warm_up_model", "firmware.kernels.warmup:warm_up_qp",
     "firmware.kernels.warmup:warm_up_control"),
)
"""The warm-ups ("module:function") in compile lanes: the first in this process."""


def load_kernels() -> list[str]:
    """Load every kernel of a run (compile the missing ones first); returns the cold warm-ups."""
    return load_or_compile(LANES, on_cold=_tell)


def _tell(n_cold: int, n_proc: int) -> None:
    print(f"wheelleg: compiling the numeric kernels for this installation ({n_cold} groups in "
          f"{n_proc} processes; once, then cached next to the sources)", file=sys.stderr,
          flush=True)
