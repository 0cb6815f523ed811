"""The PI baseline of Sec. 5.1 (paper: P = 25, I = 0.1), for comparison with the MPC.

Space and units (the paper gives only the two numbers): the PI acts per strut, on the strut
length error e_i = L_ref,i - L_i in **mm**, where L_ref = IK(pose reference) and L = the
measured encoder lengths; it commands strut forces in N:

    f_i = f_ff,i + P e_i + I Σ_k e_i(k) - D L_dot_i          (clamped to the [drives] force limit)

- P = 25 N/mm (= 25 kN/m per strut, ~24 Hz plate mode on the 6.4 kg plate: a stiff, sensible
  position servo at 3 ms, ωT ≈ 0.45).
- I = 0.1 N/mm **per sample** (the discrete sum an MCU runs, like the G/s gain): at 3 ms an
  integral time P/(I/T) ≈ 0.75 s, which removes friction and load offsets within a second. Read
  per second instead (mode "per_second"), 0.1 N/(mm s) would take minutes to act: not a working
  controller.
- f_ff = J_p(q_ref)^-1 (-w_g): the static gravity hold at the reference pose (inverse dynamics
  at rest), so the PI starts from the same physics knowledge the MPC's model has. With
  `accel_feedforward` (deviation, a computed-torque feed-forward: Eq. 11 solved for f) it is
  the inverse dynamics J_p^-1 (M_p ν̇_ref + C_p ν_ref - w_g) along the reference, whose twist and
  acceleration the caller gives (`LegController`: central differences of the reference at the
  instant the command lands); the MPC's prediction model carries the same terms.
- D L_dot (N s/m on the strut rate from the estimated twist, L_dot = J_p^T nu): deviation. A PI
  on a force-driven mass has no damping term at all (m s^3 + P s + I has no s^2 coefficient:
  unstable), so the literal PI would be a strawman that oscillates; every real servo drive
  damps with its velocity loop. D = 200 N s/m per strut gives ζ ≈ 0.7 for the plate's heave
  mode. D = 0 reproduces the literal PI.

Anti-windup: the integral term is clamped to ±max_integral_n, and it does not integrate while
the output is saturated in the direction of the error (conditional integration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware.dynamics import inverse_dynamics
from firmware.estimator import LegEstimate
from firmware.geometry import LegGeometry, PlateParams
from firmware.kinematics import inverse_kinematics, jacobian
from hal.config import Table
from hal.errors import ConfigError

MODES = ("per_sample", "per_second")
_ZERO6 = np.zeros(6)
_ZERO6.flags.writeable = False


@dataclass(frozen=True)
class PiParams:
    """`[pi]`: P N/mm, I N/mm per sample (or N/(mm s)), D N s/m, integral clamp N.

    The output clamp is the one strut-force limit, `[drives]` (the MPC's u_min_n/u_max_n), given
    at construction. accel_feedforward: add the reference's inertial forces to the feed-forward.
    """

    p_n_per_mm: float = 25.0
    i_n_per_mm: float = 0.1
    integral_mode: str = "per_sample"
    d_n_s_per_m: float = 200.0
    max_integral_n: float = 200.0
    gravity_feedforward: bool = True
    accel_feedforward: bool = True

    def __post_init__(self) -> None:
        if self.integral_mode not in MODES:
            raise ConfigError(f"PiParams: 'integral_mode' must be one of {', '.join(MODES)}")
        for name in ("p_n_per_mm", "i_n_per_mm", "d_n_s_per_m", "max_integral_n"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"PiParams: '{name}' must not be negative")

    @classmethod
    def from_table(cls, t: Table) -> PiParams:
        vals = dict(
            p_n_per_mm=t.float("p_n_per_mm", "N/mm", nonneg=True),
            i_n_per_mm=t.float("i_n_per_mm", "N/mm/sample", nonneg=True),
            integral_mode=t.str("integral_mode", choices=MODES),
            d_n_s_per_m=t.float("d_n_s_per_m", "N s/m", nonneg=True),
            max_integral_n=t.float("max_integral_n", "N", nonneg=True),
            gravity_feedforward=t.bool("gravity_feedforward"),
            accel_feedforward=t.bool("accel_feedforward"),
        )
        t.done()
        return cls(**vals)


class PiController:
    """Per-strut length PI (+ strut-rate damping, + gravity feedforward); `step` does no I/O."""

    def __init__(self, p: PiParams, geom: LegGeometry, plate: PlateParams, u_min_n: float,
                 u_max_n: float) -> None:
        """`u_min_n`/`u_max_n`: the strut force limits (N), the hardware's `[drives]` one."""
        if not u_min_n < u_max_n:
            raise ConfigError(f"PiController: u_max_n ({u_max_n}) must exceed u_min_n ({u_min_n})")
        self.p = p
        self.u_min_n = u_min_n
        self.u_max_n = u_max_n
        self._geom = geom
        self._plate = plate
        self.integral_n = np.zeros(6)  # the I term, N (state)
        self.error_mm = np.zeros(6)  # last length error, mm (telemetry)

    def reset(self) -> None:
        """Zero the integral (bumpless start)."""
        self.integral_n[:] = 0.0
        self.error_mm[:] = 0.0

    def step(self, ref_pose: np.ndarray, est: LegEstimate, dt_s: float,
             ref_twist: np.ndarray = _ZERO6, ref_accel: np.ndarray = _ZERO6) -> np.ndarray:
        """Six strut forces (N) tracking `ref_pose` (6,) m|rad from the estimate `est`;
        ref_twist (m/s, rad/s), ref_accel (m/s², rad/s²): the reference's, for the
        acceleration feed-forward (used only with `accel_feedforward`)."""
        p = self.p
        L_ref, _ = inverse_kinematics(self._geom, ref_pose)
        e_mm = (L_ref - est.lengths) * 1e3
        J = jacobian(self._geom, est.pose)
        l_dot = J.T @ est.twist
        if p.accel_feedforward:
            ff = inverse_dynamics(self._geom, self._plate, ref_pose, ref_twist, ref_accel)
        elif p.gravity_feedforward:
            ff = inverse_dynamics(self._geom, self._plate, ref_pose, _ZERO6, _ZERO6)
        else:
            ff = _ZERO6
        u_unsat = ff + p.p_n_per_mm * e_mm + self.integral_n - p.d_n_s_per_m * l_dot
        # conditional integration: not while saturated with the error pushing further out
        k_i = p.i_n_per_mm if p.integral_mode == "per_sample" else p.i_n_per_mm * dt_s
        grow = k_i * e_mm
        sat_hi = (u_unsat >= self.u_max_n) & (grow > 0)
        sat_lo = (u_unsat <= self.u_min_n) & (grow < 0)
        grow[sat_hi | sat_lo] = 0.0
        if np.isfinite(grow).all():
            self.integral_n += grow
            np.clip(self.integral_n, -p.max_integral_n, p.max_integral_n, out=self.integral_n)
        self.error_mm[:] = e_mm
        u = ff + p.p_n_per_mm * e_mm + self.integral_n - p.d_n_s_per_m * l_dot
        return np.clip(u, self.u_min_n, self.u_max_n)
