"""Body roll and pitch from the IMU: a complementary filter.

The gyro is integrated through the Euler-rate map (inverse of paper Eq. 1's T) for the fast part;
the accelerometer's specific-force direction gives roll and pitch for the slow part (valid when
the body's own acceleration is small against g), blended with time constant `tau_s`:

    phi   <- a (phi + phi_dot dt) + (1 - a) atan2(a_y, a_z)
    theta <- a (theta + theta_dot dt) + (1 - a) atan2(-a_x, sqrt(a_y² + a_z²)),   a = tau/(tau+dt)

The accelerometer's share (1 - a) is cut for a reading that disagrees with the gyro's angle by
much more than `accel_gate_rad`: it is weighted by 1 / (1 + (Δ/gate)²), Δ the angle difference.
Why: the body's own horizontal acceleration a reads as a tilt of a/g (the drive ramp's 1 m/s² =
5.8° of pitch; the roll sway ~0.8 m/s² = 4.7°), which through the 4 s filter showed as ~0.7° of
pitch that the body never had; a true tilt is followed by the gyro and never differs by that much.

Yaw is not observable from the accelerometer and is not estimated; its rate (the gyro's z, bias
removed) is fed back.

Attitude feedback (`attitude_force_corrections`, docs/controllers.md "Whole robot"): a leg that
tracks a support force has no stiffness, so a body whose CoM sits ~1.3 m above the wheels tips
like an inverted pendulum over the legs that hold pose (measured: −13° roll within 2 s with the
left legs force-tracking). Each force-tracking leg's target gets a virtual roll/pitch
spring-damper (N; sx, sy = ±1 for the leg's side, +x front, +y left):

    ΔF_i = −sy_i (k_r φ + d_r φ̇) + sx_i (k_p θ + d_p θ̇)

(roll φ > 0 lifts the left side, so the left legs push less; pitch θ > 0 lowers the nose, so the
front legs push more). The rates are the gyro's Euler rates, the angles the filter's. The
corrections are low-pass filtered (first order, `feedback_cutoff_hz`): the body's structural
vibration (~50 Hz) on the gyro, fed back through the force loop, sustained itself (measured:
support-force std 100 N standing without the filter, 40 N with no feedback at all).

An axis is fixed by the pose-holding legs only while their wheels carry load: a pair of them
on one side (front and hind) holds pitch, at one end (left and right) holds roll, and that axis
gets no feedback (fighting them costs force error, and the IMU pitch carries the drive's
acceleration). Once one of the pair's wheels is unloaded (its support force estimate below
`unloaded_below_fraction` of its support at activation), the pair holds nothing: the axis's
feedback is blended in over `unloaded_blend_s` and out again once that wheel has carried load for
`unloaded_hold_s`; it gets only the share of `max_correction_n` the always-free axes leave
(measured: over a 6 cm kerb under both sides the lifted front-right wheel left
the body's pitch free, the front-left leg ran to its stroke and the robot went over backwards).

Yaw damping (`yaw_damping_forces`): rolling, the body yawed at ~5 Hz on the legs' lateral
stiffness against the tyres, which hold the wheels sideways (the MPC's lateral loop lags: negative
damping). Every leg (`yaw_legs = "all"`; "holding": only the pose-holding ones) pushes its plate
sideways against the yaw rate r (rad/s), F_y,i = sx_i d_y r, and the tyre passes it to the body
as a yaw moment (docs/controllers.md). The two pose-holding legs' share alone was too small on
the envelope: kicked by a one-sided bump, the mode then cycled to the end of the run
(docs/tuning.md).

Levelling by the pose-holding legs (`level_z_offsets`): an axis the pose-holding legs fix is
fixed through their tyres, so a load transfer onto them (the drive ramp's M h a / L moves ~330 N
from the front pose-holding wheel to the hind one) compresses one tyre and unloads the other, and
the body tilts by the difference over the wheelbase (measured, `--legs left`, tyre stiffness
×0.5: ±3.8 mm, 0.45° of pitch within 0.5 s). Nothing else levels it: the force-tracking legs get
no feedback on that axis. Each such leg's Z reference gets an offset (m, in A; + = plate up,
the leg shorter, that corner of the body lower):

    Δz_i = −sx_i (k_l θ + d_l θ̇)   (a pair holding pitch)
    Δz_i = +sy_i (k_l φ + d_l φ̇)   (a pair holding roll)

low-passed (`level_cutoff_hz`), clamped to ±`max_level_m`. The angles are the filter's against
the level at activation, the rates the gyro's. The tilt of that axis is the body's ~1.1 Hz mode
on the pair's two tyres (`--legs left`: k L²/2 against its pitch inertia about the wheels), which
the tyres hardly damp; d_l damps it, k_l stiffens it (k_l equal to the legs' half spacing, 0.5
m/rad for a 1 m wheelbase, is a static loop gain of one: the tilt halves). Measured on the
soft-tyre ramp (docs/tuning.md): the rate term does the work; the angle term through the low-pass
is a lagged spring, which costs the force-tracking legs' error and at twice that gain
oscillates at 2.6 Hz. Applied only while the pair holds its axis (weighted by 1 − the axis's
released share) and only when some leg tracks force (the passive robot stays the baseline).
In params.toml the rate term only (d_l = 0.1 m s/rad, k_l = 0). It needs every leg's yaw
damping beside it: the pitch rate also carries the rolling yaw mode's ~4 Hz roll-pitch part, which
the lagged rate term pumped while only the pose-holding legs damped yaw (docs/tuning.md).

Heave hold (only when no leg holds pose, `--legs all`): every leg's target then integrates
through the adaptive law (type 2) and nothing fixes the body's height: any mismatch between the
sum of the targets and the weight the estimators see (~10-20 N) drove a slow, growing heave
(measured: the body sank 10 cm and rose 11 cm within 5 s). The mean plate Z of the legs (in A,
up = the body sinking onto the wheels) against its value at activation gets a soft spring-damper,
common to all legs:  ΔF_h = k_h (z̄ - z̄_0) + d_h ż̄  (N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.config import Table


@dataclass(frozen=True)
class AttitudeParams:
    """`[attitude]` in firmware/params.toml."""

    tau_s: float
    accel_gate_rad: float = math.inf
    roll_stiffness_n_per_rad: float = 0.0
    roll_damping_n_s_per_rad: float = 0.0
    pitch_stiffness_n_per_rad: float = 0.0
    pitch_damping_n_s_per_rad: float = 0.0
    max_correction_n: float = 300.0
    feedback_cutoff_hz: float = 3.0
    yaw_lateral_n_s_per_rad: float = 0.0
    yaw_longitudinal_n_s_per_rad: float = 0.0
    yaw_cutoff_hz: float = 15.0
    yaw_legs: str = "holding"
    heave_stiffness_n_per_m: float = 0.0
    heave_damping_n_s_per_m: float = 0.0
    unloaded_below_fraction: float = 0.0
    unloaded_hold_s: float = 0.0
    unloaded_blend_s: float = 0.0
    level_stiffness_m_per_rad: float = 0.0
    level_damping_m_s_per_rad: float = 0.0
    level_cutoff_hz: float = 3.0
    max_level_m: float = 0.0

    @classmethod
    def from_table(cls, t: Table) -> AttitudeParams:
        def gain(key: str, unit: str) -> float:
            return t.float(key, unit, nonneg=True, max=1.0e6)

        p = cls(
            tau_s=t.float("tau_s", "s", positive=True),
            accel_gate_rad=t.float("accel_gate_rad", "rad", positive=True),
            roll_stiffness_n_per_rad=gain("roll_stiffness_n_per_rad", "N/rad"),
            roll_damping_n_s_per_rad=gain("roll_damping_n_s_per_rad", "N s/rad"),
            pitch_stiffness_n_per_rad=gain("pitch_stiffness_n_per_rad", "N/rad"),
            pitch_damping_n_s_per_rad=gain("pitch_damping_n_s_per_rad", "N s/rad"),
            max_correction_n=t.float("max_correction_n", "N", nonneg=True, max=2000.0),
            feedback_cutoff_hz=t.float("feedback_cutoff_hz", "Hz", positive=True, max=200.0),
            yaw_lateral_n_s_per_rad=gain("yaw_lateral_n_s_per_rad", "N s/rad"),
            yaw_longitudinal_n_s_per_rad=gain("yaw_longitudinal_n_s_per_rad", "N s/rad"),
            yaw_cutoff_hz=t.float("yaw_cutoff_hz", "Hz", positive=True, max=200.0),
            yaw_legs=t.str("yaw_legs", choices=YAW_LEGS),
            heave_stiffness_n_per_m=gain("heave_stiffness_n_per_m", "N/m"),
            heave_damping_n_s_per_m=gain("heave_damping_n_s_per_m", "N s/m"),
            unloaded_below_fraction=t.float("unloaded_below_fraction", "1", nonneg=True, max=1.0),
            unloaded_hold_s=t.float("unloaded_hold_s", "s", nonneg=True, max=10.0),
            unloaded_blend_s=t.float("unloaded_blend_s", "s", nonneg=True, max=10.0),
            level_stiffness_m_per_rad=t.float("level_stiffness_m_per_rad", "m/rad", nonneg=True,
                                              max=10.0),
            level_damping_m_s_per_rad=t.float("level_damping_m_s_per_rad", "m s/rad",
                                              nonneg=True, max=10.0),
            level_cutoff_hz=t.float("level_cutoff_hz", "Hz", positive=True, max=200.0),
            max_level_m=t.float("max_level_m", "m", nonneg=True, max=0.1),
        )
        t.done()
        return p


YAW_LEGS = ("holding", "all")

# leg order LF, LH, RF, RH (docs/conventions.md): +1 front / left
LEG_SIGN_X = (1.0, -1.0, 1.0, -1.0)
LEG_SIGN_Y = (1.0, 1.0, -1.0, -1.0)


def attitude_force_corrections(
    p: AttitudeParams, roll: float, pitch: float, roll_rate: float, pitch_rate: float,
    n_legs: int = 4,
) -> np.ndarray:
    """ΔF_i (N) per leg from body roll/pitch (rad) and their rates (rad/s); see the module doc."""
    mr = p.roll_stiffness_n_per_rad * roll + p.roll_damping_n_s_per_rad * roll_rate
    mp = p.pitch_stiffness_n_per_rad * pitch + p.pitch_damping_n_s_per_rad * pitch_rate
    sx = np.asarray(LEG_SIGN_X[:n_legs])
    sy = np.asarray(LEG_SIGN_Y[:n_legs])
    lim = p.max_correction_n
    return np.minimum(np.maximum(-sy * mr + sx * mp, -lim), lim)


def level_z_offsets(
    p: AttitudeParams, roll: float, pitch: float, roll_rate: float, pitch_rate: float,
    pitch_legs: np.ndarray | None = None, roll_legs: np.ndarray | None = None, n_legs: int = 4,
) -> np.ndarray:
    """Δz_i (m, in A, + = plate up) per leg from the body's roll/pitch (rad) and their rates
    (rad/s), on the legs whose pair holds pitch (`pitch_legs`, weights 0..1) or roll
    (`roll_legs`), before the low-pass; see the module doc."""
    lp = p.level_stiffness_m_per_rad * pitch + p.level_damping_m_s_per_rad * pitch_rate
    lr = p.level_stiffness_m_per_rad * roll + p.level_damping_m_s_per_rad * roll_rate
    sx = np.asarray(LEG_SIGN_X[:n_legs])
    sy = np.asarray(LEG_SIGN_Y[:n_legs])
    wp = np.zeros(n_legs) if pitch_legs is None else np.asarray(pitch_legs, dtype=float)
    wr = np.zeros(n_legs) if roll_legs is None else np.asarray(roll_legs, dtype=float)
    lim = p.max_level_m
    return np.minimum(np.maximum(-sx * wp * lp + sy * wr * lr, -lim), lim)


def yaw_damping_forces(p: AttitudeParams, yaw_rate: float, n_legs: int = 4) -> np.ndarray:
    """(n_legs, 2) X, Y forces (N) the struts put on each plate against a body yaw rate (rad/s).

    The reaction on the body is a yaw moment -Σ x_i F_y,i + Σ y_i F_x,i: with F_y,i = d_y sx_i r
    and F_x,i = -d_x sy_i r it is -(4 a d_y + 4 b d_x) r for leg positions (±a, ±b).
    """
    sx = np.asarray(LEG_SIGN_X[:n_legs])
    sy = np.asarray(LEG_SIGN_Y[:n_legs])
    lim = p.max_correction_n
    fx = np.minimum(np.maximum(-sy * p.yaw_longitudinal_n_s_per_rad * yaw_rate, -lim), lim)
    fy = np.minimum(np.maximum(sx * p.yaw_lateral_n_s_per_rad * yaw_rate, -lim), lim)
    return np.stack([fx, fy], axis=1)


class AttitudeFeedback:
    """`attitude_force_corrections`, low-pass filtered; `update` once per control period."""

    def __init__(self, p: AttitudeParams, n_legs: int = 4,
                 holding: tuple[int, ...] = ()) -> None:
        self.p = p
        self.n_legs = n_legs
        self.corrections = np.zeros(n_legs)
        # an axis the pose-holding legs fix while their wheels are loaded (module doc): two
        # holding legs on one side (front and hind) fix pitch, two at one end (left and right)
        # fix roll; `*_free`: the axis is never fixed
        hold = set(holding)
        self._pitch_pairs = tuple(pr for pr in ((0, 1), (2, 3)) if set(pr) <= hold)
        self._roll_pairs = tuple(pr for pr in ((0, 2), (1, 3)) if set(pr) <= hold)
        self.pitch_free = not self._pitch_pairs
        self.roll_free = not self._roll_pairs
        # the share (0..1) of each axis's feedback applied now: 1 on a free axis, blended in
        # while a fixing pair has an unloaded wheel
        self.pitch_weight = float(self.pitch_free)
        self.roll_weight = float(self.roll_free)
        self.support_ref = np.zeros(n_legs)  # each leg's support force at activation (N)
        self._loaded_s = np.full(n_legs, math.inf)  # how long each wheel has carried load (s)
        # any pose-holding leg fixes the body's height (through its tyre); none: heave is free
        self.heave_free = not hold
        self.heave_ref = 0.0

        self.roll_ref = 0.0
        self.pitch_ref = 0.0
        # yaw damping: (n_legs, 2) X, Y forces on each plate in A (N)
        self.yaw_forces = np.zeros((n_legs, 2))
        # the yaw mode is damped only when some leg tracks force (the passive robot, every leg
        # holding pose, is the baseline); "holding": the pose-holding legs, or every leg when all
        # of them track force; "all": every leg (measured: two legs' share let the mode cycle)
        tracking = set(range(n_legs)) - hold
        sel = (() if not tracking else hold if p.yaw_legs == "holding" and hold
               else range(n_legs))
        self._yaw_mask = np.array([float(i in sel) for i in range(n_legs)])
        self._yaw_mask_f = tuple(float(m) for m in self._yaw_mask)
        # per leg, bound once: the signs, the yaw gains with their sign ((-sy) d_x, sx d_y: the
        # same products `update` formed each cycle) and the yaw mask
        self._leg_consts = tuple(
            (LEG_SIGN_X[i], LEG_SIGN_Y[i], -LEG_SIGN_Y[i] * p.yaw_longitudinal_n_s_per_rad,
             LEG_SIGN_X[i] * p.yaw_lateral_n_s_per_rad, self._yaw_mask_f[i])
            for i in range(n_legs))
        # levelling: each leg's Z reference offset (m, in A); the legs of a pair that fixes an
        # axis level it, only when some leg tracks force (the passive robot is the baseline)
        self.z_level = np.zeros(n_legs)
        self._level_pitch = tuple(
            float(bool(tracking) and any(i in pr for pr in self._pitch_pairs))
            for i in range(n_legs))
        self._level_roll = tuple(
            float(bool(tracking) and any(i in pr for pr in self._roll_pairs))
            for i in range(n_legs))
        gains = p.level_stiffness_m_per_rad > 0.0 or p.level_damping_m_s_per_rad > 0.0
        self.levels = gains and (any(self._level_pitch) or any(self._level_roll))

    def reset(self, att: AttitudeFilter | None = None,
              plate_z: np.ndarray | None = None, support: np.ndarray | None = None) -> None:
        """Start from zero corrections; the level reference is the attitude `att` reads now, the
        height reference the legs' mean plate Z `plate_z` (m, in A) now, the wheels' load
        reference each leg's support force estimate `support` (N) now.

        Like the force targets (the support forces measured at activation), the attitude to hold
        is the one the robot stands at when it is enabled: the IMU's own tilt error (accelerometer
        bias 0.02 m/s² = 0.12°) is then no set-point error. Fed back, it tilted the body at
        activation and the right wheels crept sideways at ~1 cm/s (docs/controllers.md).
        """
        self.corrections[:] = 0.0
        self.yaw_forces[:] = 0.0
        self.roll_ref = att.roll if att is not None else 0.0
        self.pitch_ref = att.pitch if att is not None else 0.0
        self.heave_ref = float(np.mean(plate_z)) if plate_z is not None else 0.0
        self.support_ref[:] = support if support is not None else 0.0
        self._loaded_s[:] = math.inf
        self.pitch_weight = float(self.pitch_free)
        self.roll_weight = float(self.roll_free)
        self.z_level[:] = 0.0

    def update(self, att: AttitudeFilter, dt_s: float, plate_z: np.ndarray | None = None,
               plate_z_rate: np.ndarray | None = None,
               support: np.ndarray | None = None) -> np.ndarray:
        """Low-passed corrections (N) from the filter `att`; when heave is free, the legs' plate
        Z (m) and Z rates (m/s) in A; `support`: each leg's support force estimate (N), which
        frees an axis whose pose-holding pair has an unloaded wheel (module doc). Also updates
        the pose-holding legs' levelling offsets `z_level` (m)."""
        # scalar loops over the legs: the same arithmetic as `attitude_force_corrections` and
        # `yaw_damping_forces` (their numpy form is the reference), without small-array calls
        p = self.p
        if support is not None and (self._pitch_pairs or self._roll_pairs):
            self._track_load(support, dt_s)
        rf, pf = self.roll_weight, self.pitch_weight
        roll, pitch = rf * (att.roll - self.roll_ref), pf * (att.pitch - self.pitch_ref)
        mr = p.roll_stiffness_n_per_rad * roll + p.roll_damping_n_s_per_rad * (rf * att.roll_rate)
        mp = (p.pitch_stiffness_n_per_rad * pitch
              + p.pitch_damping_n_s_per_rad * (pf * att.pitch_rate))
        lim = p.max_correction_n
        # a released axis (fixed while loaded) gets only the clamp's share the free axes leave
        # (measured: on a kerb the released pitch saturated the clamp and the roll feedback of
        # the same legs had no authority left: roll -8 deg)
        mr_rel, mp_rel = (0.0 if self.roll_free else mr), (0.0 if self.pitch_free else mp)
        mr, mp = mr - mr_rel, mp - mp_rel
        heave = None
        if self.heave_free and plate_z is not None and plate_z_rate is not None:
            n = len(plate_z)
            dz = sum(float(z) for z in plate_z) / n - self.heave_ref
            heave = (p.heave_stiffness_n_per_m * dz
                     + p.heave_damping_n_s_per_m * (sum(float(v) for v in plate_z_rate) / n))
        alpha, alpha_y = self._alphas(dt_s)
        c, yf = self.corrections, self.yaw_forces
        # the filter states as Python floats, written back once (no numpy scalar per element)
        cl, yl = c.tolist(), yf.tolist()
        r = att.yaw_rate
        for i, (sx, sy, kx, ky, m) in enumerate(self._leg_consts):
            raw = min(max(-sy * mr + sx * mp, -lim), lim)
            rest = lim - abs(raw)
            raw += min(max(-sy * mr_rel + sx * mp_rel, -rest), rest)
            if heave is not None:
                raw = min(max(raw + heave, -lim), lim)
            cl[i] += alpha * (raw - cl[i])
            fx = min(max(kx * r, -lim), lim) * m
            fy = min(max(ky * r, -lim), lim) * m
            yi = yl[i]
            yi[0] += alpha_y * (fx - yi[0])
            yi[1] += alpha_y * (fy - yi[1])
        c[:] = cl
        yf[:] = yl
        if self.levels:
            self._level(att, dt_s)
        return c

    def _level(self, att: AttitudeFilter, dt_s: float) -> None:
        """The levelling offsets of the pose-holding legs (module doc; `level_z_offsets` is the
        numpy reference of the raw offsets)."""
        p = self.p
        lim = p.max_level_m
        wp, wr = 1.0 - self.pitch_weight, 1.0 - self.roll_weight
        pitch, roll = att.pitch - self.pitch_ref, att.roll - self.roll_ref
        lp = wp * (p.level_stiffness_m_per_rad * pitch
                   + p.level_damping_m_s_per_rad * att.pitch_rate)
        lr = wr * (p.level_stiffness_m_per_rad * roll
                   + p.level_damping_m_s_per_rad * att.roll_rate)
        alpha = self._alpha_level(dt_s)
        z = self.z_level
        for i in range(self.n_legs):
            raw = (-LEG_SIGN_X[i] * self._level_pitch[i] * lp
                   + LEG_SIGN_Y[i] * self._level_roll[i] * lr)
            raw = min(max(raw, -lim), lim)
            z[i] += alpha * (raw - z[i])

    def _alpha_level(self, dt_s: float) -> float:
        """First-order low-pass factor of the levelling offsets for period dt_s (cached)."""
        if self._alpha_level_dt != dt_s:
            self._alpha_level_v = 1.0 - math.exp(-2.0 * math.pi * self.p.level_cutoff_hz * dt_s)
            self._alpha_level_dt = dt_s
        return self._alpha_level_v

    _alpha_level_dt: float = -1.0
    _alpha_level_v: float = 0.0

    def _track_load(self, support: np.ndarray, dt_s: float) -> None:
        """Advance each wheel's loaded time and blend each fixed axis's weight towards 1 while a
        wheel of its fixing pair is unloaded (or loaded for less than the hold time), else 0."""
        p = self.p
        if p.unloaded_below_fraction <= 0.0:
            return
        # as Python floats, written back once (no numpy scalar per leg and comparison)
        loaded = self._loaded_s.tolist()
        ref = self.support_ref.tolist()
        sup = np.asarray(support, dtype=float).tolist()
        frac = p.unloaded_below_fraction
        for i in range(self.n_legs):
            if sup[i] < frac * ref[i]:
                loaded[i] = 0.0
            elif loaded[i] < math.inf:
                loaded[i] += dt_s
        self._loaded_s[:] = loaded
        step = dt_s / p.unloaded_blend_s if p.unloaded_blend_s > 0.0 else 1.0
        hold = p.unloaded_hold_s
        if self._pitch_pairs:
            fixed = any(loaded[a] >= hold and loaded[b] >= hold for a, b in self._pitch_pairs)
            self.pitch_weight = _towards(self.pitch_weight, 0.0 if fixed else 1.0, step)
        if self._roll_pairs:
            fixed = any(loaded[a] >= hold and loaded[b] >= hold for a, b in self._roll_pairs)
            self.roll_weight = _towards(self.roll_weight, 0.0 if fixed else 1.0, step)

    def _alphas(self, dt_s: float) -> tuple[float, float]:
        """First-order low-pass factors of the corrections and the yaw forces for period dt_s
        (the period is fixed: computed once, not two exp() per cycle)."""
        if self._alpha_dt != dt_s:
            self._alpha = (1.0 - math.exp(-2.0 * math.pi * self.p.feedback_cutoff_hz * dt_s),
                           1.0 - math.exp(-2.0 * math.pi * self.p.yaw_cutoff_hz * dt_s))
            self._alpha_dt = dt_s
        return self._alpha

    _alpha_dt: float = -1.0
    _alpha: tuple[float, float] = (0.0, 0.0)


class AttitudeFilter:
    """Roll and pitch (rad) of the body frame R in the world from gyro (rad/s) and accel (m/s²)."""

    def __init__(self, p: AttitudeParams) -> None:
        self._tau = p.tau_s
        self._gate = p.accel_gate_rad
        self.roll = 0.0
        self.pitch = 0.0
        self.roll_rate = 0.0
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0
        self.gyro_bias = np.zeros(3)
        self._bias_sum = np.zeros(3)
        self._bias_n = 0
        self._started = False

    def reset(self) -> None:
        self._started = False
        self.roll = self.pitch = 0.0
        self.roll_rate = self.pitch_rate = self.yaw_rate = 0.0
        self.gyro_bias[:] = 0.0
        self._bias_sum[:] = 0.0
        self._bias_n = 0

    def update(self, gyro: np.ndarray, accel: np.ndarray, dt_s: float,
               at_rest: bool = False) -> tuple[float, float]:
        """One filter step; `at_rest`: the caller knows the body is still (braked, not driving),
        so the gyro reads its bias (rad/s), which is averaged and removed from then on.

        Why: a gyro bias b leaves a steady angle error b·tau (0.1°/s × 4 s = 0.4°) that the
        attitude feedback would then hold the body at, reached with the slow time constant tau:
        a roll drift of the whole body while it is controlled.
        """
        if at_rest:
            self._bias_sum += gyro
            self._bias_n += 1
            self.gyro_bias = self._bias_sum / self._bias_n
        # scalar bias removal: the same IEEE subtraction as the array form, no temporary array
        b = self.gyro_bias
        ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
        roll_acc = math.atan2(ay, az)
        pitch_acc = math.atan2(-ax, math.hypot(ay, az))
        if not self._started:
            self.roll, self.pitch = roll_acc, pitch_acc
            self._started = True
            return self.roll, self.pitch
        p = float(gyro[0]) - float(b[0])
        q = float(gyro[1]) - float(b[1])
        r = float(gyro[2]) - float(b[2])
        roll, pitch = self.roll, self.pitch
        sr, cr = math.sin(roll), math.cos(roll)
        cp = math.cos(pitch)
        tp = math.tan(pitch)
        roll_dot = p + (q * sr + r * cr) * tp
        pitch_dot = q * cr - r * sr
        if abs(cp) < 1e-6:  # gimbal lock: hold the accelerometer's answer
            roll_dot = pitch_dot = 0.0
        self.roll_rate, self.pitch_rate = roll_dot, pitch_dot
        self.yaw_rate = r  # body-frame z rate; = the yaw rate for a near-level body
        k = dt_s / (self._tau + dt_s)  # the accelerometer's share, 1 - a
        roll_g = roll + roll_dot * dt_s
        pitch_g = pitch + pitch_dot * dt_s
        gate = self._gate
        # `_gated` inline (one call per axis less): delta / (1 + (delta/gate)²)
        d = roll_acc - roll_g
        roll = roll_g + k * (d / (1.0 + (d / gate) ** 2))
        d = pitch_acc - pitch_g
        pitch = pitch_g + k * (d / (1.0 + (d / gate) ** 2))
        self.roll, self.pitch = roll, pitch
        return roll, pitch


def _towards(x: float, goal: float, step: float) -> float:
    """x moved towards goal by at most step (a rate-limited blend weight)."""
    return min(x + step, goal) if goal > x else max(x - step, goal)


def _gated(delta: float, gate: float) -> float:
    """An accelerometer innovation (rad) weighted by 1 / (1 + (delta/gate)²) (module doc)."""
    return delta / (1.0 + (delta / gate) ** 2)
