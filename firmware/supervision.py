"""Per-cycle plausibility detectors the supervisor runs on the readings it gets (pure, no I/O).

Each detector is built once with its thresholds and preallocated state, then `update()`d once per
control cycle with the cycle's readings; it returns a preallocated boolean mask (one entry per
channel, e.g. per strut) that stays valid until the next `update()`. Nothing here allocates per
call, reads a clock or touches a bus: the caller (firmware/app.py) decides what a flagged channel
means (treat the reading as invalid this cycle, time the node out, FAULT).

Detectors (units SI; T = control period, s):

- `RangeCheck`: lo <= x <= hi, physical limits tighter than the DBC's field range (e.g. the
  strut stroke, the load cell's rated force). NaN fails.
- `RateCheck`: |x_k - x_{k-1}| <= max_rate * T + margin: no physical signal jumps (a strut length
  cannot change faster than the drive's top speed). The first cycle after `reset()` passes.
- `LengthRateConsistency`: the encoder's length step and its own velocity signal agree (paper
  Eq. 10 gives both from one twist): |ΔL - ½(v_k + v_{k-1}) T| <= tol. A length frozen while the
  velocity moves, a velocity stuck at 0 while the length moves, and a length jump all break it.
- `StuckSignal`: a channel whose value does not change at all (|Δx| < quantum / 2) for `cycles`
  cycles in a row while its expected rate says it must move (|rate| * T >= arm_quanta * quantum:
  the count of encoder quanta the strut must travel per cycle). The expected rate is the caller's:
  the drive's velocity signal, or the strut rates J_pᵀ ν the model predicts from the commanded
  forces (Eq. 10), so a jammed strut or a braking drive is seen against the model.
  False-alarm margin: a moving strut at |rate| >= arm_quanta·quantum/T repeats a count only if
  its speed drops below one quantum per cycle; `cycles` such cycles in a row while the expected
  rate stays armed is the margin (docs/faults.md gives the longest run seen per scenario).
- `ForceTracking`: a force-controlled drive's load cell follows its command through the current
  loop (first order, time constant tau, after `delay_cycles` cycles of transport):
  f̂_k = f̂_{k-1} + α (u_{k-d} - f̂_{k-1}), α = 1 - exp(-T/tau); a strut whose
  |f_k - f̂_k| > tol_n + tol_rel·|f̂_k| (friction: a fraction of the motor force plus a floor)
  for `cycles` cycles in a row is not following: jammed, braking on its own, ignoring commands,
  or its load cell is biased. Only meaningful while the drive is commanded FORCE (`reset()` at
  activation; the first `settle_cycles` after it are not judged: the start transient).
- `Debounce`: a mask that has been true `cycles` cycles in a row (any detector's output).
"""

from __future__ import annotations

import numpy as np


class RangeCheck:
    """lo <= x <= hi per channel (NaN fails)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = np.array(lo, dtype=float)
        self.hi = np.array(hi, dtype=float)
        if self.lo.shape != self.hi.shape or not (self.lo <= self.hi).all():
            raise ValueError("RangeCheck: lo and hi must have one shape and lo <= hi")
        self.bad = np.zeros(self.lo.shape, dtype=bool)
        self._ok = np.zeros(self.lo.shape, dtype=bool)

    def update(self, x: np.ndarray) -> np.ndarray:
        """Mask of channels outside [lo, hi] (True = implausible)."""
        np.greater_equal(x, self.lo, out=self._ok)
        np.logical_and(self._ok, np.less_equal(x, self.hi, out=self.bad), out=self._ok)
        np.logical_not(self._ok, out=self.bad)
        return self.bad


class RateCheck:
    """|x_k - x_{k-1}| <= max_rate * period + margin per channel."""

    def __init__(self, max_rate: np.ndarray, period_s: float, margin: np.ndarray | float = 0.0
                 ) -> None:
        if not period_s > 0:
            raise ValueError("RateCheck: period_s must be positive")
        self.limit = np.asarray(max_rate, dtype=float) * period_s + np.asarray(margin, float)
        n = self.limit.shape
        self.bad = np.zeros(n, dtype=bool)
        self._prev = np.zeros(n)
        self._step = np.zeros(n)
        self._primed = False

    def reset(self) -> None:
        """Forget the previous value (after a timeout or at activation)."""
        self._primed = False

    def update(self, x: np.ndarray) -> np.ndarray:
        if self._primed:
            np.subtract(x, self._prev, out=self._step)
            np.abs(self._step, out=self._step)
            # NaN steps are implausible too: not (step <= limit)
            np.less_equal(self._step, self.limit, out=self.bad)
            np.logical_not(self.bad, out=self.bad)
        else:
            self.bad[:] = False
            self._primed = True
        self._prev[:] = x
        return self.bad


class LengthRateConsistency:
    """|ΔL - ½(v_k + v_{k-1}) T| <= tol per strut: length and velocity signals tell one story."""

    def __init__(self, n: int, period_s: float, tol_m: float) -> None:
        if not period_s > 0 or not tol_m > 0:
            raise ValueError("LengthRateConsistency: period_s and tol_m must be positive")
        # 0-d arrays: a Python scalar in a ufunc call would be converted (allocated) per call
        self._half_t = np.array(-0.5 * period_s)
        self.tol = np.array(float(tol_m))
        self.bad = np.zeros(n, dtype=bool)
        self.residual = np.zeros(n)  # |ΔL - ½(v_k + v_{k-1}) T| of the last update, m
        self._l = np.zeros(n)
        self._v = np.zeros(n)
        self._was_valid = np.zeros(n, dtype=bool)
        self._both = np.zeros(n, dtype=bool)
        self._primed = False

    def reset(self) -> None:
        self._primed = False

    def update(self, lengths_m: np.ndarray, rates_mps: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """`valid`: channels whose reading is fresh this cycle (default all); a channel is judged
        only when it was valid this cycle and the last (a stale value is no step)."""
        if self._primed:
            r = self.residual
            np.add(rates_mps, self._v, out=r)
            np.multiply(r, self._half_t, out=r)
            r += lengths_m
            r -= self._l
            np.abs(r, out=r)
            np.less_equal(r, self.tol, out=self.bad)
            np.logical_not(self.bad, out=self.bad)
            if valid is not None:
                np.logical_and(valid, self._was_valid, out=self._both)
                np.logical_and(self.bad, self._both, out=self.bad)
        else:
            self.bad[:] = False
            self._primed = True
        self._l[:] = lengths_m
        self._v[:] = rates_mps
        if valid is not None:
            self._was_valid[:] = valid
        return self.bad


class StuckSignal:
    """A value frozen for `cycles` cycles while its expected rate says it must move."""

    def __init__(self, n: int, quantum: float, period_s: float, arm_quanta: float, cycles: int
                 ) -> None:
        if not (quantum > 0 and period_s > 0 and arm_quanta >= 1 and cycles >= 1):
            raise ValueError("StuckSignal: quantum, period_s > 0, arm_quanta >= 1, cycles >= 1")
        self.half_q = np.array(0.5 * quantum)
        self.arm_rate = np.array(arm_quanta * quantum / period_s)
        self.cycles = np.array(int(cycles), dtype=np.int64)
        self._one = np.array(1, dtype=np.int64)
        self.run = np.zeros(n, dtype=np.int64)  # consecutive frozen-while-armed cycles
        self._next = np.zeros(n, dtype=np.int64)
        self.max_run = np.zeros(n, dtype=np.int64)  # the longest so far (false-alarm margin)
        self.bad = np.zeros(n, dtype=bool)
        self._prev = np.zeros(n)
        self._d = np.zeros(n)
        self._hit = np.zeros(n, dtype=bool)
        self._arm = np.zeros(n, dtype=bool)
        self._primed = False

    def reset(self) -> None:
        self._primed = False
        self.run[:] = 0

    def update(self, x: np.ndarray, expected_rate: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """`valid`: channels whose reading is fresh this cycle (default all); an invalid one
        keeps its run and its last value (a lost frame neither counts nor clears)."""
        if self._primed:
            np.subtract(x, self._prev, out=self._d)
            np.abs(self._d, out=self._d)
            np.less(self._d, self.half_q, out=self._hit)
            np.abs(expected_rate, out=self._d)
            np.greater_equal(self._d, self.arm_rate, out=self._arm)
            np.logical_and(self._hit, self._arm, out=self._hit)
            np.add(self.run, self._one, out=self._next)
            # a move, or a rate too low to demand one, resets the run
            np.multiply(self._next, self._hit, out=self._next)
            if valid is None:
                np.copyto(self.run, self._next)
            else:
                np.copyto(self.run, self._next, where=valid)
            np.maximum(self.max_run, self.run, out=self.max_run)
        self._primed = True
        if valid is None:
            np.copyto(self._prev, x)
        else:
            np.copyto(self._prev, x, where=valid)
        np.greater_equal(self.run, self.cycles, out=self.bad)
        return self.bad


class ForceTracking:
    """|measured - predicted strut force| beyond friction for `cycles` cycles (module doc)."""

    def __init__(self, n: int, period_s: float, tau_s: float, delay_cycles: int, tol_n: float,
                 tol_rel: float, cycles: int, settle_cycles: int = 0) -> None:
        if not (period_s > 0 and tau_s >= 0 and delay_cycles >= 0 and tol_n > 0
                and tol_rel >= 0 and cycles >= 1 and settle_cycles >= 0):
            raise ValueError("ForceTracking: period_s, tol_n > 0; tau_s, delay_cycles, "
                             "tol_rel, settle_cycles >= 0; cycles >= 1")
        self.settle_cycles = int(settle_cycles)  # after reset: the start transient is not judged
        self._left = 0
        self.alpha = np.array(1.0 if tau_s == 0 else -np.expm1(-period_s / tau_s))
        self.tol_n = np.array(float(tol_n))
        self.tol_rel = np.array(float(tol_rel))
        self.cycles = np.array(int(cycles), dtype=np.int64)
        self._one = np.array(1, dtype=np.int64)
        self._hist = np.zeros((delay_cycles + 1, n))  # ring of the last commands
        self._rows = [self._hist[j] for j in range(delay_cycles + 1)]  # views, made once
        self._i = 0
        self.predicted = np.zeros(n)
        self.residual = np.zeros(n)  # |f - f̂| of the last update, N
        self.run = np.zeros(n, dtype=np.int64)
        self.max_run = np.zeros(n, dtype=np.int64)
        self.bad = np.zeros(n, dtype=bool)
        self._lim = np.zeros(n)
        self._hit = np.zeros(n, dtype=bool)
        self._d = np.zeros(n)

    @property
    def settling(self) -> bool:
        """True while the start transient after `reset()` is not judged."""
        return self._left > 0

    def reset(self, forces_n: np.ndarray) -> None:
        """Start from the measured forces (bumpless, as the controllers start)."""
        self._hist[:] = forces_n
        self.predicted[:] = forces_n
        self.run[:] = 0
        self.bad[:] = False
        self._left = self.settle_cycles

    def update(self, forces_n: np.ndarray, command_n: np.ndarray,
               valid: np.ndarray | None = None) -> np.ndarray:
        """`forces_n`: this cycle's load cells; `command_n`: the command sent last cycle;
        `valid`: channels whose reading is fresh (default all; a stale one is not judged)."""
        rows = self._rows
        self._i = (self._i + 1) % len(rows)
        np.copyto(rows[self._i], command_n)
        u = rows[(self._i + 1) % len(rows)]  # the oldest: passed delay_cycles updates ago
        np.subtract(u, self.predicted, out=self._d)
        np.multiply(self._d, self.alpha, out=self._d)
        np.add(self.predicted, self._d, out=self.predicted)
        np.subtract(forces_n, self.predicted, out=self.residual)
        np.abs(self.residual, out=self.residual)
        np.abs(self.predicted, out=self._lim)
        np.multiply(self._lim, self.tol_rel, out=self._lim)
        np.add(self._lim, self.tol_n, out=self._lim)
        np.greater(self.residual, self._lim, out=self._hit)
        if valid is not None:
            np.logical_and(self._hit, valid, out=self._hit)
        if self._left > 0:
            self._left -= 1
            self._hit.fill(False)
        np.add(self.run, self._one, out=self.run)
        np.multiply(self.run, self._hit, out=self.run)
        np.maximum(self.max_run, self.run, out=self.max_run)
        np.greater_equal(self.run, self.cycles, out=self.bad)
        return self.bad


class Debounce:
    """True once the input mask has been true `cycles` cycles in a row, per channel."""

    def __init__(self, n: int, cycles: int) -> None:
        if cycles < 1:
            raise ValueError("Debounce: cycles >= 1")
        self.cycles = np.array(int(cycles), dtype=np.int64)
        self._one = np.array(1, dtype=np.int64)
        self.count = np.zeros(n, dtype=np.int64)
        self.out = np.zeros(n, dtype=bool)

    def reset(self) -> None:
        self.count[:] = 0
        self.out[:] = False

    def update(self, mask: np.ndarray) -> np.ndarray:
        np.add(self.count, self._one, out=self.count)
        np.multiply(self.count, mask, out=self.count)
        np.greater_equal(self.count, self.cycles, out=self.out)
        return self.out
