"""The supervisor's rules on the readings and on the whole robot (pure; firmware/app.py acts).

Two rule sets, each built once with preallocated state and `update()`d once per control cycle
(nothing allocates on a cycle without a finding; a reason string is built only when a rule fires):

`SensorChecks` (every leg, every mode once readings flow; SI units, T = control period):
- stuck encoder: `StuckSignal` on the strut lengths, armed by the drive's own velocity signal
  (|v| T >= `stuck_arm_quanta` DBC quanta) for `stuck_cycles` cycles -> FAULT; only on struts
  commanded FORCE: a braked strut stands still by design, and its velocity signal (a 1 ms
  difference) shows the brake's vibration while the 3 ms count stays put;
- length/velocity consistency: `LengthRateConsistency` (paper Eq. 10 gives both from one twist)
  beyond `consistency_tol_m`: the cycle's reading is not used; `consistency_cycles` in a row ->
  FAULT;
- frozen load cell: a force reading that repeats to within half a DBC quantum for
  `loadcell_frozen_cycles` cycles (a live cell's noise, ~10 quanta, never does) -> FAULT;
- force tracking: `ForceTracking` of each load cell against the command sent (through
  `control.actuator_lag_s` and `force_delay_cycles`), tolerance `force_tol_n` +
  `force_tol_rel`·|f̂| for `force_cycles` cycles, only while FORCE is commanded and not for
  `force_settle_s` after activation, never on a braked (rigid-mission) leg, which has no
  command -> FAULT (a jammed strut, a drive braking on its own or ignoring commands, a biased
  load cell).
A strut flagged by any of them this cycle makes its leg's reading unusable (the controller repeats
its command), so no suspect reading reaches a controller.

`RobotChecks` (the robot with an IMU, in ACTIVE):
- tilt: |roll| or |pitch| of the IMU attitude beyond `tilt_limit_deg` -> FAULT;
- support loss: a force-tracking leg's support force (estimator, Z of the external wrench, N)
  below `support_min_n` for `support_loss_s` -> FAULT (a pose-holding leg's wheel may lift: the
  rigid robot's three-point stance over a bump; the tilt rule guards it);
- sustained saturation: a commanded leg with a strut command at `saturation_fraction` of the
  MPC's force limit for `saturation_s` -> DEGRADE (braked struts; a braked leg's command is
  computed, never sent, and neither it nor that leg's support is judged);
- oscillation: the RMS of the body roll and pitch rates through a band-pass
  (`oscillation_band_hz`, second-order, then a mean square over `oscillation_window_s`) beyond
  `oscillation_limit_radps` -> DEGRADE (braked struts: a passive robot cannot limit-cycle).
DEGRADE is ACTIVE -> STANDBY, latched (no re-enable without an operator); FAULT is FAULT -> BRAKE
-> SAFE. Both command BRAKE on every strut. `max_*` attributes keep the largest value of each
monitored quantity since the last `reset()`: the false-alarm margin (docs/faults.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware.kernels import supervision as ks
from firmware.supervision import Debounce, ForceTracking, LengthRateConsistency, StuckSignal
from hal.config import Table

NONE, DEGRADE, FAULT = 0, 1, 2
"""`RobotChecks.update` results: nothing, degrade to braked struts (STANDBY), FAULT."""


@dataclass(frozen=True)
class SupervisionParams:
    """`[supervision]`: the thresholds of the rules in the module docstring (SI, from the TOML's
    labelled units)."""

    stuck_arm_quanta: float
    stuck_cycles: int
    consistency_tol_m: float
    consistency_cycles: int
    loadcell_frozen_cycles: int
    force_tol_n: float
    force_tol_rel: float
    force_cycles: int
    force_settle_s: float
    force_delay_cycles: int
    tilt_limit_rad: float
    support_min_n: float
    support_loss_s: float
    saturation_fraction: float
    saturation_s: float
    oscillation_band_hz: tuple[float, float]
    oscillation_limit_radps: float
    oscillation_window_s: float

    @classmethod
    def from_table(cls, t: Table) -> SupervisionParams:
        band = t.floats("oscillation_band_hz", "Hz", length=2, positive=True)
        if not band[0] < band[1]:
            raise t.error("oscillation_band_hz", "must be [low, high] with low < high")
        p = cls(
            stuck_arm_quanta=t.float("stuck_arm_quanta", "quanta", min=1.0),
            stuck_cycles=t.int("stuck_cycles", "cycles", min=1),
            consistency_tol_m=t.float("consistency_tol_m", "m", positive=True),
            consistency_cycles=t.int("consistency_cycles", "cycles", min=1),
            loadcell_frozen_cycles=t.int("loadcell_frozen_cycles", "cycles", min=2),
            force_tol_n=t.float("force_tol_n", "N", positive=True),
            force_tol_rel=t.float("force_tol_rel", "-", nonneg=True, max=1.0),
            force_cycles=t.int("force_cycles", "cycles", min=1),
            force_settle_s=t.float("force_settle_s", "s", nonneg=True),
            force_delay_cycles=t.int("force_delay_cycles", "cycles", min=0),
            tilt_limit_rad=math.radians(
                t.float("tilt_limit_deg", "deg", positive=True, max=90.0)),
            support_min_n=t.float("support_min_n", "N", nonneg=True),
            support_loss_s=t.float("support_loss_s", "s", positive=True),
            saturation_fraction=t.float("saturation_fraction", "-", positive=True, max=1.0),
            saturation_s=t.float("saturation_s", "s", positive=True),
            oscillation_band_hz=(float(band[0]), float(band[1])),
            oscillation_limit_radps=t.float("oscillation_limit_radps", "rad/s", positive=True),
            oscillation_window_s=t.float("oscillation_window_s", "s", positive=True),
        )
        t.done()
        return p


class SensorChecks:
    """The plausibility rules of every leg's readings, vectorised over legs × struts."""

    def __init__(self, p: SupervisionParams, n_legs: int, period_s: float, length_quantum_m: float,
                 force_quantum_n: float, lag_s: float, braked_legs: tuple[int, ...] = (),
                 *, compiled: bool = True) -> None:
        """`braked_legs`: legs whose struts are braked, never commanded (a rigid mission): no
        command to track, so the force-tracking rule does not judge them. `compiled`: run the
        rules as one kernel (firmware/kernels/supervision.py), else the detectors one by one
        (the numpy reference the kernel tests hold it to)."""
        n = 6 * n_legs
        self.n_legs = n_legs
        self.lengths = np.zeros(n)
        self.velocities = np.zeros(n)
        self.forces = np.zeros(n)
        self.valid = np.zeros(n, dtype=bool)
        self.commands = np.zeros(n)  # the force commands sent last cycle, N
        self.stuck = StuckSignal(n, length_quantum_m, period_s, p.stuck_arm_quanta, p.stuck_cycles)
        self.consistency = LengthRateConsistency(n, period_s, p.consistency_tol_m)
        self.inconsistent = Debounce(n, p.consistency_cycles)
        self.frozen_cell = StuckSignal(n, force_quantum_n, period_s, 1.0, p.loadcell_frozen_cycles)
        self._always = np.full(n, np.inf)  # a live load cell always moves (its noise)
        self.tracking = ForceTracking(n, period_s, lag_s, p.force_delay_cycles, p.force_tol_n,
                                      p.force_tol_rel, p.force_cycles,
                                      round(p.force_settle_s / period_s))
        self._commanded = np.ones(n, dtype=bool)  # struts that receive FORCE when forcing
        for i in braked_legs:
            self._commanded[6 * i:6 * i + 6] = False
        self._judged = np.zeros(n, dtype=bool)
        self._forced = np.zeros(n)  # 1.0 on the struts commanded FORCE now, 0.0 braked
        self._stuck_rate = np.zeros(n)  # the velocities that arm the stuck rule (m/s)
        self.suspect = np.zeros(n, dtype=bool)  # strut readings not to be used this cycle
        self.leg_suspect = np.zeros(n_legs, dtype=bool)
        self._by_leg = self.suspect.reshape(n_legs, 6)  # a view: one reduction for every leg
        self._views = [slice(6 * i, 6 * i + 6) for i in range(n_legs)]
        self._forcing = False
        self.fault = ""  # the first rule that fired ("" = none)
        self._compiled = compiled
        self._bind_kernel_state(n)

    def _bind_kernel_state(self, n: int) -> None:
        """Put every array the rules keep into the kernel's three blocks (views: the detectors
        and the kernel share one state; layout in firmware/kernels/supervision.py)."""
        st, co, de, fz, tr = (self.stuck, self.consistency, self.inconsistent, self.frozen_cell,
                              self.tracking)
        F, N, B = (np.zeros((ks.F_ROWS, n)), np.zeros((ks.I_ROWS, n), dtype=np.int64),
                   np.zeros((ks.B_ROWS, n), dtype=bool))
        for block, rows in (
            (F, ((ks.F_L, self, "lengths"), (ks.F_V, self, "velocities"), (ks.F_F, self, "forces"),
                 (ks.F_U, self, "commands"), (ks.F_S_PREV, st, "_prev"), (ks.F_C_L, co, "_l"),
                 (ks.F_C_V, co, "_v"), (ks.F_C_RES, co, "residual"), (ks.F_Z_PREV, fz, "_prev"),
                 (ks.F_T_PRED, tr, "predicted"), (ks.F_T_RES, tr, "residual"))),
            (N, ((ks.I_S_RUN, st, "run"), (ks.I_S_MAX, st, "max_run"), (ks.I_D_COUNT, de, "count"),
                 (ks.I_Z_RUN, fz, "run"), (ks.I_Z_MAX, fz, "max_run"), (ks.I_T_RUN, tr, "run"),
                 (ks.I_T_MAX, tr, "max_run"))),
            (B, ((ks.B_VALID, self, "valid"), (ks.B_CMD, self, "_commanded"),
                 (ks.B_JUDGED, self, "_judged"), (ks.B_S_BAD, st, "bad"), (ks.B_C_BAD, co, "bad"),
                 (ks.B_C_WAS, co, "_was_valid"), (ks.B_D_OUT, de, "out"), (ks.B_Z_BAD, fz, "bad"),
                 (ks.B_T_BAD, tr, "bad"), (ks.B_SUSPECT, self, "suspect"))),
        ):
            for row, obj, name in rows:
                block[row] = getattr(obj, name)
                setattr(obj, name, block[row])
        self._F, self._N, self._B = F, N, B
        self._by_leg = self.suspect.reshape(self.n_legs, 6)
        c = np.zeros(ks.C_LEN)
        c[ks.C_S_HALF_Q], c[ks.C_S_ARM] = st.half_q, st.arm_rate
        c[ks.C_C_HALF_T], c[ks.C_C_TOL] = co._half_t, co.tol
        c[ks.C_Z_HALF_Q] = fz.half_q
        c[ks.C_T_ALPHA], c[ks.C_T_TOL_N], c[ks.C_T_TOL_REL] = tr.alpha, tr.tol_n, tr.tol_rel
        self._c = c
        self._s = np.zeros(ks.S_LEN, dtype=np.int64)
        self._s[[ks.S_S_CYCLES, ks.S_D_CYCLES, ks.S_Z_CYCLES, ks.S_T_CYCLES]] = (
            st.cycles, de.cycles, fz.cycles, tr.cycles)

    def load(self, i: int, lengths: np.ndarray, velocities: np.ndarray, forces: np.ndarray,
             valid: np.ndarray, command: np.ndarray) -> None:
        """Leg i's readings of this cycle (valid: encoder and load cell both fresh, per strut)
        and the command sent to it last cycle."""
        v = self._views[i]
        self.lengths[v] = lengths
        self.velocities[v] = velocities
        self.forces[v] = forces
        self.valid[v] = valid
        self.commands[v] = command

    def activate(self) -> None:
        """FORCE commands start now: force tracking from the measured forces (bumpless)."""
        self.tracking.reset(self.forces)
        self._forcing = True
        self._forced[:] = self._commanded

    def stop_forcing(self) -> None:
        self._forcing = False
        self._forced[:] = 0.0

    def update(self) -> bool:
        """Run every rule on the loaded readings; True when one fired (`fault` names it)."""
        if not self._compiled:
            return self._update_ref()
        st, co, fz, tr, s = self.stuck, self.consistency, self.frozen_cell, self.tracking, self._s
        s[ks.S_S_PRIMED] = st._primed
        s[ks.S_C_PRIMED] = co._primed
        s[ks.S_Z_PRIMED] = fz._primed
        forcing = self._forcing
        s[ks.S_FORCING] = forcing
        if forcing:  # ForceTracking.update's ring and settling bookkeeping
            n_rows = len(tr._rows)
            tr._i = (tr._i + 1) % n_rows
            s[ks.S_T_NEW] = tr._i
            s[ks.S_T_OLD] = (tr._i + 1) % n_rows
            s[ks.S_T_SETTLING] = tr._left > 0
            if tr._left > 0:
                tr._left -= 1
        fired = ks.sensor_checks_into(self._F, self._N, self._B, tr._hist, self._c, s,
                                      self.leg_suspect)
        st._primed = co._primed = fz._primed = True
        if fired and not self.fault:
            self.fault = _reason(((st.bad, "encoder stuck"),
                                  (self.inconsistent.out, "length and velocity disagree"),
                                  (fz.bad, "load cell frozen"),
                                  (tr.bad if forcing else None, _FORCE_REASON)))
        return bool(fired)

    def _update_ref(self) -> bool:
        """The numpy reference of `update`: the detectors one after the other."""
        valid = self.valid
        np.multiply(self.velocities, self._forced, out=self._stuck_rate)
        s = self.stuck.update(self.lengths, self._stuck_rate, valid)
        c = self.consistency.update(self.lengths, self.velocities, valid)
        d = self.inconsistent.update(c)
        z = self.frozen_cell.update(self.forces, self._always, valid)
        np.logical_or(s, c, out=self.suspect)
        np.logical_or(self.suspect, z, out=self.suspect)
        fired = bool(s.any() or d.any() or z.any())
        f = None
        if self._forcing:
            np.logical_and(valid, self._commanded, out=self._judged)
            f = self.tracking.update(self.forces, self.commands, self._judged)
            np.logical_or(self.suspect, f, out=self.suspect)
            fired = fired or bool(f.any())
        self._by_leg.any(axis=1, out=self.leg_suspect)
        if fired and not self.fault:
            self.fault = _reason(((s, "encoder stuck"), (d, "length and velocity disagree"),
                                  (z, "load cell frozen"), (f, _FORCE_REASON)))
        return fired


_FORCE_REASON = ("force does not follow its command (jammed strut, braking or ignoring drive, "
                 "or biased load cell)")


def _reason(rules) -> str:
    """'legL strut S: what' of the first rule whose mask has a strut set."""
    for mask, what in rules:
        if mask is not None and mask.any():
            k = int(np.argmax(mask))
            return f"leg{k // 6} strut {k % 6 + 1}: {what}"
    return ""


class RobotChecks:
    """Whole-robot rules on the IMU attitude and rates, the legs' support and their commands."""

    def __init__(self, p: SupervisionParams, n_legs: int, period_s: float, u_max_n: float,
                 support_legs: tuple[int, ...] | None = None,
                 braked_legs: tuple[int, ...] = ()) -> None:
        """`support_legs`: the legs whose support is watched (default all): the force-tracking
        ones; a pose-holding leg's wheel lifting is the rigid robot's three-point stance.
        `braked_legs`: legs braked, never commanded (a rigid mission): neither their support nor
        the saturation of their (unsent) commands is judged."""
        self.p = p
        self.n_legs = n_legs
        legs = tuple(range(n_legs)) if support_legs is None else support_legs
        self.support_legs = tuple(i for i in legs if i not in braked_legs)
        self.commanded_legs = tuple(i for i in range(n_legs) if i not in braked_legs)
        self._T = period_s
        self._support_cycles = max(1, math.ceil(p.support_loss_s / period_s))
        self._sat_cycles = max(1, math.ceil(p.saturation_s / period_s))
        self._sat_n = p.saturation_fraction * u_max_n
        self.unloaded = [0] * n_legs  # consecutive cycles below support_min_n
        self.saturated = [0] * n_legs  # consecutive cycles with a strut at the limit
        self.band = BandRms(p.oscillation_band_hz, p.oscillation_window_s, period_s)
        self._mags = np.zeros((n_legs, 6))  # |commands|, N
        self.reset()

    def reset(self) -> None:
        """At activation: counters, filters and margins start over."""
        self.unloaded = [0] * self.n_legs
        self.saturated = [0] * self.n_legs
        self.band.reset()
        self.max_tilt_rad = 0.0
        self.min_support_n = math.inf
        self.max_unloaded_s = 0.0
        self.max_saturated_s = 0.0
        self.max_oscillation_radps = 0.0
        self.reason = ""

    @property
    def oscillation_radps(self) -> float:
        """RMS of the band-passed body roll and pitch rates, rad/s."""
        return self.band.rms

    def update(self, roll: float, pitch: float, gyro_x: float, gyro_y: float,
               support_n: np.ndarray, commands: np.ndarray) -> int:
        """One ACTIVE cycle; returns NONE, DEGRADE or FAULT (`reason` says why)."""
        p = self.p
        tilt = max(abs(roll), abs(pitch))
        self.max_tilt_rad = max(self.max_tilt_rad, tilt)
        if tilt > p.tilt_limit_rad:
            self.reason = (f"tilt {math.degrees(tilt):.1f} deg beyond "
                           f"{math.degrees(p.tilt_limit_rad):.1f} deg")
            return FAULT
        T = self._T
        for i in self.support_legs:
            f = float(support_n[i])
            self.min_support_n = min(self.min_support_n, f)
            self.unloaded[i] = self.unloaded[i] + 1 if f < p.support_min_n else 0
            self.max_unloaded_s = max(self.max_unloaded_s, self.unloaded[i] * T)
            if self.unloaded[i] >= self._support_cycles:
                self.reason = (f"support lost: leg{i} below {p.support_min_n:.0f} N for "
                               f"{p.support_loss_s:.2f} s")
                return FAULT
        # every leg's largest |command| in two array calls (not two per leg)
        mags = self._mags if self._mags.shape == commands.shape else np.empty(commands.shape)
        self._mags = mags
        np.abs(commands, out=mags)
        peak = mags.max(axis=1).tolist()
        for i in self.commanded_legs:
            sat = peak[i] >= self._sat_n
            self.saturated[i] = self.saturated[i] + 1 if sat else 0
            self.max_saturated_s = max(self.max_saturated_s, self.saturated[i] * T)
            if self.saturated[i] >= self._sat_cycles:
                self.reason = (f"struts saturated: leg{i} at {self._sat_n:.0f} N for "
                               f"{p.saturation_s:.2f} s; struts braked")
                return DEGRADE
        osc = self.band.update(gyro_x, gyro_y)
        self.max_oscillation_radps = max(self.max_oscillation_radps, osc)
        if osc > p.oscillation_limit_radps:
            lo, hi = p.oscillation_band_hz
            self.reason = (f"oscillation: body rate {osc:.3f} rad/s RMS in {lo:g}-{hi:g} Hz "
                           f"beyond {p.oscillation_limit_radps:g}; struts braked")
            return DEGRADE
        return NONE


class BandRms:
    """The oscillation monitor's measure: two signals (body roll and pitch rate, rad/s) each
    through a second-order band-pass `band_hz`, their summed squares through a first-order mean
    with time constant `window_s`; `rms` = its square root (rad/s). One sample per `period_s`."""

    def __init__(self, band_hz: tuple[float, float], window_s: float, period_s: float) -> None:
        self._bp = _bandpass_coefficients(band_hz[0], band_hz[1], period_s)
        self._alpha = -math.expm1(-period_s / window_s)
        self.reset()

    def reset(self) -> None:
        self._z = [[0.0, 0.0], [0.0, 0.0]]  # biquad states of the two signals
        self.mean_square = 0.0

    @property
    def rms(self) -> float:
        return math.sqrt(self.mean_square)

    def update(self, x: float, y: float) -> float:
        """One sample of both signals; returns the RMS after it."""
        bp, z = self._bp, self._z
        a = _biquad(bp, z[0], x)
        b = _biquad(bp, z[1], y)
        self.mean_square += self._alpha * (a * a + b * b - self.mean_square)
        return math.sqrt(self.mean_square)


def _bandpass_coefficients(lo_hz: float, hi_hz: float, period_s: float
                           ) -> tuple[float, float, float, float, float]:
    """Second-order band-pass (bilinear, 0 dB at the centre sqrt(lo·hi)): b0, b1, b2, a1, a2."""
    f0 = math.sqrt(lo_hz * hi_hz)
    nyquist = 0.5 / period_s
    if not hi_hz < nyquist:
        raise ValueError(f"oscillation band {lo_hz}-{hi_hz} Hz reaches the Nyquist frequency "
                         f"{nyquist:.0f} Hz of the control period")
    w0 = 2.0 * math.pi * f0 * period_s
    q = f0 / (hi_hz - lo_hz)
    alpha = math.sin(w0) / (2.0 * q)
    a0 = 1.0 + alpha
    return (alpha / a0, 0.0, -alpha / a0, -2.0 * math.cos(w0) / a0, (1.0 - alpha) / a0)


def _biquad(c: tuple[float, float, float, float, float], z: list[float], x: float) -> float:
    """One sample through a transposed direct-form-II biquad with state z (updated)."""
    b0, b1, b2, a1, a2 = c
    y = b0 * x + z[0]
    z[0] = b1 * x - a1 * y + z[1]
    z[1] = b2 * x - a2 * y
    return y
