"""Real-time scheduling of this process: SCHED_FIFO and CPU pinning, where the system permits."""

from __future__ import annotations

import contextlib
import os


class RtScheduling:
    """SCHED_FIFO at `priority` and pinning to `cpu`, where permitted; restored on exit.

    `notes` says, one line each, what was applied and what the system did not permit.
    """

    def __init__(self, priority: int | None, cpu: int | None) -> None:
        self.priority = priority
        self.cpu = cpu
        self.notes: list[str] = []
        self._old_policy: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None

    def __enter__(self) -> RtScheduling:
        if self.priority is not None:
            try:
                self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.notes.append(f"SCHED_FIFO priority {self.priority}")
            except (OSError, AttributeError) as e:
                self._old_policy = None
                self.notes.append(f"SCHED_FIFO not permitted ({_why(e)}): normal scheduling")
        if self.cpu is not None:
            try:
                self._old_affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cpu})
                self.notes.append(f"pinned to CPU {self.cpu}")
            except (OSError, AttributeError, ValueError) as e:
                self._old_affinity = None
                self.notes.append(f"CPU pinning to {self.cpu} not permitted ({_why(e)})")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, self._old_policy[0], os.sched_param(self._old_policy[1]))
        if self._old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._old_affinity)


def _why(e: Exception) -> str:
    return getattr(e, "strerror", None) or str(e) or type(e).__name__


def default_cpu() -> int | None:
    """The highest CPU this process may run on (None where affinity is not supported)."""
    try:
        return max(os.sched_getaffinity(0))
    except (AttributeError, OSError, ValueError):
        return None
