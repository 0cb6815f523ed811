"""The G/s module of Fig. 1: integral action on the pose error, added to the MPC's reference.

The MPC predicts with the nominal model; friction, pretension and mass mismatch leave a steady
offset that no finite-horizon prediction removes. The G/s block integrates the tracking error
e = y_r - y (m, rad) and shifts the reference handed to the MPC:

    y_ref,mpc = y_r + c,    c_k = clamp(c_{k-1} + P · e_k)                (mode "per_sample")

Interpretation (the paper gives only "G/s", Fig. 1, and "gain P = 0.12", Sec. 4): P is the gain
per sample of a discrete integrator, dimensionless. At 0.5 ms that is an integral time constant
T/P ≈ 4.2 ms, at 3 ms ≈ 25 ms: in both cases slower than the MPC's own tracking (a few samples)
and fast enough to remove an offset well within a 2 Hz sine period, which is what Fig. 6 shows.
Read as a continuous P/s (mode "per_second", c += P·e·T) the same 0.12 s⁻¹ would need ~8 s to
act, far too slow for anything in the paper; that mode is kept for tuning in SI.

Anti-windup: c is clamped per axis to ±`max_correction` (m, m, m, rad, rad, rad), and the
caller can freeze integration (`freeze=True`) while the inner loop is saturated or in fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.config import Table
from hal.errors import ConfigError

MODES = ("per_sample", "per_second")


@dataclass(frozen=True)
class GsParams:
    """`[gs]`: gain P (per sample, or s⁻¹ in "per_second"), clamp (6,) m|rad, mode, enabled axes."""

    gain: float = 0.12
    mode: str = "per_sample"
    max_correction: tuple[float, ...] = (0.02, 0.02, 0.02, 0.05, 0.05, 0.05)
    axes: tuple[bool, ...] = (True,) * 6

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"GsParams: 'mode' must be one of {', '.join(MODES)}")
        if not self.gain >= 0:
            raise ConfigError(f"GsParams: 'gain' must not be negative (got {self.gain})")
        if len(self.max_correction) != 6 or any(not m >= 0 for m in self.max_correction):
            raise ConfigError("GsParams: 'max_correction' must be 6 non-negative numbers")
        if len(self.axes) != 6:
            raise ConfigError("GsParams: 'axes' must have 6 entries")

    @classmethod
    def from_table(cls, t: Table) -> GsParams:
        """Parse `[gs]`; problems name the file and the dotted key."""
        gain = t.float("gain", "-", nonneg=True)
        mode = t.str("mode", choices=MODES)
        clamp = t.floats("max_correction", "m|rad", length=6, nonneg=True)
        axes = t.floats("axes", "0|1", length=6, min=0.0, max=1.0)
        t.done()
        if any(a not in (0.0, 1.0) for a in axes):
            raise t.error("axes", "entries must be 0 or 1")
        return cls(gain=gain, mode=mode, max_correction=clamp, axes=tuple(a == 1.0 for a in axes))


class GsModule:
    """Discrete integrator with clamp; `step` does no I/O and keeps its state in `correction`."""

    def __init__(self, p: GsParams) -> None:
        self.p = p
        self._clamp = np.asarray(p.max_correction, dtype=float)
        self._neg_clamp = -self._clamp
        self._mask = np.asarray(p.axes, dtype=float)
        # the integrator's gain per axis, by mode (per_second: times the period, set in `step`)
        self._k_mask = self._mask * p.gain if p.mode == "per_sample" else None
        self._k_dt = -1.0
        self._k_per_s = self._mask
        self._w = np.zeros(6)
        self.correction = np.zeros(6)

    def reset(self) -> None:
        """Zero the integral (bumpless start)."""
        self.correction[:] = 0.0

    def gains(self, dt_s: float) -> np.ndarray:
        """The integrator's gain per axis (6,) at period dt_s s (-, the mode's; reused array)."""
        km = self._k_mask
        if km is None:  # per_second: k = gain·T, recomputed only when T changes
            if dt_s != self._k_dt:
                self._k_dt = dt_s
                self._k_per_s = (self.p.gain * dt_s) * self._mask
            km = self._k_per_s
        return km

    def kernel_args(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(gains, clamp, -clamp, correction): `step`'s arrays for the compiled leg path
        (firmware/kernels/control.py `gs_step_into`, which updates `correction` in place)."""
        return self.gains(dt_s), self._clamp, self._neg_clamp, self.correction

    def step(self, error: np.ndarray, dt_s: float, *, freeze: bool = False) -> np.ndarray:
        """Correction (6,) m|rad to add to the MPC reference, after integrating e = y_r - y.

        dt_s: the period, s (used by mode "per_second"). freeze: hold the integral this cycle.
        A non-finite error is not integrated (the last correction is kept).
        """
        if not freeze:
            e = np.asarray(error, dtype=float)
            if np.isfinite(e).all():
                km = self.gains(dt_s)
                w = self._w
                np.multiply(km, e, out=w)
                c = self.correction
                c += w
                np.minimum(np.maximum(c, self._neg_clamp, out=c), self._clamp, out=c)
        return self.correction.copy()
