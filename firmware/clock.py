"""The firmware's one clock interface, and the only module in firmware/ that reads wall time.

Two readings, kept apart on purpose:

- `now_ns()` is the firmware's time base (integer ns since boot). Everything the firmware decides
  (deadlines, timeouts, telemetry stamps) uses it. In lockstep simulation it is sim time, set by the
  harness, so runs are deterministic; on a real bus it is the OS monotonic clock.
- `perf_ns()` is a performance counter used ONLY to measure execution times (executive statistics,
  overrun detection). Its values are never fed back into control and are marked nondeterministic
  in telemetry.

`SimClock` takes its performance counter as a constructor argument so that tests inject a fake one
whose value advances on demand (an overrunning task without a busy-wait).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from firmware.errors import FirmwareError

DEFAULT_SPIN_NS = 200_000
"""Last stretch of `MonotonicClock.sleep_until` spent spinning, ns (Linux sleeps overshoot by
~50-100 µs; spinning the last 0.2 ms keeps the wake-up jitter to a few µs)."""


class ClockError(FirmwareError, ValueError):
    """A clock was set to a time that breaks its contract (backwards, not an integer)."""


@runtime_checkable
class Clock(Protocol):
    """What the firmware may ask of time."""

    def now_ns(self) -> int:
        """The firmware's time base: integer ns since boot (monotonic)."""
        ...

    def perf_ns(self) -> int:
        """A performance counter, ns, ONLY for measuring execution times (arbitrary origin)."""
        ...


def _check_int(name: str, value: object) -> int:
    # bool is an int subclass; True ns is always a bug
    if not isinstance(value, int) or isinstance(value, bool):
        raise ClockError(f"{name} must be an integer number of ns, got {value!r}")
    return value


class SimClock:
    """Sim time, set by the lockstep harness; never advances by itself.

    Parameters
    ----------
    t_ns : int
        Initial time, ns (default 0 = boot).
    perf : callable returning int, optional
        The performance counter behind `perf_ns()` (default the OS high-resolution counter).
        Tests inject a fake to make execution times exact.
    """

    __slots__ = ("_perf", "_t_ns")

    def __init__(self, t_ns: int = 0, *, perf: Callable[[], int] | None = None) -> None:
        self._t_ns = _check_int("t_ns", t_ns)
        if self._t_ns < 0:
            raise ClockError(f"t_ns must be >= 0, got {t_ns}")
        self._perf = perf if perf is not None else time.perf_counter_ns

    def now_ns(self) -> int:
        """The time last set by the harness, ns."""
        return self._t_ns

    def perf_ns(self) -> int:
        """Performance counter, ns (measurement only; nondeterministic unless injected)."""
        return self._perf()

    def set(self, t_ns: int) -> None:
        """Move sim time to `t_ns` (ns). Refuses going back: sim time is monotonic."""
        _check_int("t_ns", t_ns)
        if t_ns < self._t_ns:
            raise ClockError(
                f"sim clock cannot go back: set({t_ns}) is before now ({self._t_ns} ns)"
            )
        self._t_ns = t_ns

    def advance(self, dt_ns: int) -> None:
        """Move sim time forward by `dt_ns` >= 0 (ns)."""
        _check_int("dt_ns", dt_ns)
        if dt_ns < 0:
            raise ClockError(f"sim clock cannot go back: advance({dt_ns})")
        self._t_ns += dt_ns


class MonotonicClock:
    """The OS monotonic clock, re-based so that construction is t = 0 (boot)."""

    __slots__ = ("_t0",)

    def __init__(self) -> None:
        self._t0 = time.monotonic_ns()

    def now_ns(self) -> int:
        """ns since construction (monotonic, not affected by wall-clock changes)."""
        return time.monotonic_ns() - self._t0

    def perf_ns(self) -> int:
        """Performance counter, ns (measurement only)."""
        return time.perf_counter_ns()

    def sleep_until(self, t_ns: int, spin_ns: int = DEFAULT_SPIN_NS) -> int:
        """Block until `now_ns() >= t_ns`; return the `now_ns()` reading at wake-up.

        Sleeps through all but the last `spin_ns` (ns), then spins on the clock, because an OS
        sleep may overshoot but never returns early enough to matter here. Returns at once if the
        deadline has passed (the caller counts that as a deadline miss).
        """
        _check_int("t_ns", t_ns)
        _check_int("spin_ns", spin_ns)
        if spin_ns < 0:
            raise ClockError(f"spin_ns must be >= 0, got {spin_ns}")
        now = self.now_ns()
        remaining = t_ns - now
        if remaining > spin_ns:
            time.sleep((remaining - spin_ns) * 1e-9)
            now = self.now_ns()
        while now < t_ns:
            now = self.now_ns()
        return now
