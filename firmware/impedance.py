"""The outer loops along the leg's Z: support-force error → Z offset of the pose reference.

Support force F (N) = vertical force of the ground on the wheel, positive when it pushes up
(docs/conventions.md). Sign convention: the output `z_offset_m` is added to the Z reference in
frame A (Z up). If F exceeds its target the leg must retract: the plate moves UP (z_offset
grows); if F is below its target the leg extends (plate moves down).

Both laws are written in e = z_offset - x_r (m, up positive) and Δf = F - F_r (N). The ground as
a spring of stiffness k_env at height x_env (the plate Z at which the wheel just touches):
F = k_env (x_env - z), so a larger e lowers F: negative feedback through the environment.

Constant impedance (Eqs. 14-19, the paper's comparison controller):
    M ë + B ė + K e = Δf                                               (Eq. 15 along Z)
    x_r = x_env - F_r / k_env                                          (Eq. 19)
with x_env, k_env the *nominal* environment (parameters). On a spring ground whose true x_env
differs from the nominal one it settles to the Eq. (18) error
    Δf_ss = K / (K + k_env) · [k_env (x_env - x_r) - F_r].
Discretised semi-implicitly like Eq. (27):
    ë(n) = (Δf(n) - B ė(n-1) - K e(n-1)) / M,  ė(n) = ė(n-1) + ë(n) T,  e(n) = e(n-1) + ė(n) T.

Adaptive variable impedance (Eqs. 20-27): K = 0 and an adaptive damping term. Eq. (26) writes it
as Δb(t) = b w(t) / ê(t), which divides by ê (singular whenever ê crosses 0, i.e. at the target
pose). Substituted into Eq. (25) the division cancels: Δb ė = b w. The evident intent is Jung,
Hsia & Bonitz's force-tracking law, which we implement exactly:
    m ë + b (ė + w) = Δf,   w(t) = w(t - λ) + η (F_r(t - λ) - F(t - λ)) / b,   λ = T,
iterated like Eq. (27):
    w(n)  = w(n-1) + η (F_r(n-1) - F(n-1)) / b        (the previous sample's error: delay λ)
    ë(n)  = (Δf(n) - b (ė(n-1) + w(n))) / m
    ė(n)  = ė(n-1) + ë(n) T,    e(n) = e(n-1) + ė(n) T,    z_offset = e.
Signs follow the convention above and match Eqs. (25)-(26) (f - f_env on the left, f_env - f in
w). With K = 0 the law integrates the force error, so F → F_r for any k_env; w adds a second
integral against a moving environment (slopes). The stability bound of Eq. (40),
0 < η < bλ / (bλ + m), needs the control period, which the run owns (the profile): it is checked
when the parameters load with `period_s=` (every run), when `AdaptiveImpedance` is built with its
period, and again whenever `step` is called with another period.

Limits (both laws): |ė| ≤ max_rate_m_per_s and |z_offset| ≤ max_offset_m (the strut stroke). At a
limit the velocity is zeroed and, for the adaptive law, w stops integrating in the direction that
would push further into it (anti-windup).

Anti-windup across the loops: `step(..., hold=True)` (the caller's: struts at their force limit,
on this leg or on another) keeps e and w and zeroes ė, so the offset stops growing while the
struts cannot deliver more force; the Eq. (19) feed-forward x_r of the constant law still
follows its target.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware.errors import FirmwareError
from hal.config import Table
from hal.errors import ConfigError


class ImpedanceError(FirmwareError, ValueError):
    """The adaptive law was stepped at a period for which η violates Eq. (40)."""


def eta_bound(b: float, m: float, period_s: float) -> float:
    """Upper bound of η from Eq. (40): bλ / (bλ + m), λ = period_s (s), b N·s/m, m kg."""
    return b * period_s / (b * period_s + m)


@dataclass
class ImpedanceState:
    """e (m, up positive), ė (m/s), w (m/s, adaptive only), df_prev (N): Δf of the last sample."""

    e: float = 0.0
    e_dot: float = 0.0
    w: float = 0.0
    df_prev: float = 0.0


@dataclass(frozen=True)
class ConstantImpedanceParams:
    """`[impedance.constant]`: M kg, B N·s/m, K N/m; nominal environment; limits."""

    mass_kg: float = 2.0
    damping_n_s_per_m: float = 150.0
    stiffness_n_per_m: float = 2000.0
    env_stiffness_n_per_m: float = 2.0e5
    env_touch_offset_m: float = 0.0032
    max_offset_m: float = 0.12
    max_rate_m_per_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "damping_n_s_per_m", "env_stiffness_n_per_m", "max_offset_m",
                     "max_rate_m_per_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ConstantImpedanceParams: '{name}' must be positive")
        if not self.stiffness_n_per_m >= 0:
            raise ConfigError("ConstantImpedanceParams: 'stiffness_n_per_m' must not be negative")

    @classmethod
    def from_table(cls, t: Table) -> ConstantImpedanceParams:
        p = cls(
            mass_kg=t.float("mass_kg", "kg", positive=True),
            damping_n_s_per_m=t.float("damping_n_s_per_m", "N s/m", positive=True),
            stiffness_n_per_m=t.float("stiffness_n_per_m", "N/m", nonneg=True),
            env_stiffness_n_per_m=t.float("env_stiffness_n_per_m", "N/m", positive=True),
            env_touch_offset_m=t.float("env_touch_offset_m", "m"),
            max_offset_m=t.float("max_offset_m", "m", positive=True),
            max_rate_m_per_s=t.float("max_rate_m_per_s", "m/s", positive=True),
        )
        t.done()
        return p


@dataclass(frozen=True)
class AdaptiveImpedanceParams:
    """`[impedance.adaptive]`: m kg, b N·s/m, η (-), limits; Eq. (40) needs the run's period."""

    mass_kg: float = 2.0
    damping_n_s_per_m: float = 150.0
    eta: float = 0.02
    max_offset_m: float = 0.12
    max_rate_m_per_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "damping_n_s_per_m", "eta", "max_offset_m", "max_rate_m_per_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"AdaptiveImpedanceParams: '{name}' must be positive")

    @classmethod
    def from_table(cls, t: Table, *, period_s: float | None = None) -> AdaptiveImpedanceParams:
        """Parse; check Eq. (40) at `period_s` (s) when given (else at `AdaptiveImpedance`)."""
        m = t.float("mass_kg", "kg", positive=True)
        b = t.float("damping_n_s_per_m", "N s/m", positive=True)
        eta = t.float("eta", "-")
        max_off = t.float("max_offset_m", "m", positive=True)
        max_rate = t.float("max_rate_m_per_s", "m/s", positive=True)
        t.done()
        bound = 1.0 if period_s is None else eta_bound(b, m, float(period_s))
        if not 0.0 < eta < bound:
            raise t.error(
                "eta",
                f"= {eta} violates the stability bound of Eq. (40): 0 < eta < b*lambda/"
                f"(b*lambda + m) = {bound:.6g} (b = {b} N s/m, m = {m} kg, lambda = {period_s} s)",
            )
        return cls(m, b, eta, max_off, max_rate)


def impedance_from_table(
    t: Table, *, period_s: float | None = None
) -> tuple[ConstantImpedanceParams, AdaptiveImpedanceParams]:
    """Parse `[impedance]` with its sub-tables `constant` and `adaptive`."""
    c = ConstantImpedanceParams.from_table(t.table("constant"))
    a = AdaptiveImpedanceParams.from_table(t.table("adaptive"), period_s=period_s)
    t.done()
    return c, a


def _integrate(st: ImpedanceState, acc: float, dt_s: float, max_rate: float, lo: float,
               hi: float) -> None:
    """Semi-implicit Euler (Eq. 27), rate clamp on ė, stroke clamp e ∈ [lo, hi] (m)."""
    st.e_dot = min(max(st.e_dot + acc * dt_s, -max_rate), max_rate)
    st.e += st.e_dot * dt_s
    if st.e > hi:
        st.e, st.e_dot = hi, min(st.e_dot, 0.0)
    elif st.e < lo:
        st.e, st.e_dot = lo, max(st.e_dot, 0.0)


class ConstantImpedance:
    """Eqs. (14)-(19); `step` returns the Z offset (m) of the reference, no I/O."""

    def __init__(self, p: ConstantImpedanceParams) -> None:
        self.p = p
        self.state = ImpedanceState()
        self.z_offset_m = 0.0

    def reset(self, e0_m: float = 0.0) -> None:
        self.state = ImpedanceState(e=e0_m)
        self.z_offset_m = 0.0

    def x_r(self, f_target: float) -> float:
        """Eq. (19) as an offset from the base reference: x_env - F_r / k_env, m."""
        return self.p.env_touch_offset_m - f_target / self.p.env_stiffness_n_per_m

    def step(self, f_meas: float, f_target: float, dt_s: float, *, hold: bool = False) -> float:
        """Z offset (m, up) from the measured and target support forces (N) over dt_s s;
        hold: struts saturated, the state is kept (module doc)."""
        p, st = self.p, self.state
        df = f_meas - f_target
        x_r = self.x_r(f_target)
        if hold:
            st.e_dot = 0.0
        elif df == df:  # a NaN measurement is not integrated
            acc = (df - p.damping_n_s_per_m * st.e_dot - p.stiffness_n_per_m * st.e) / p.mass_kg
            # the stroke limit applies to the whole offset x_r + e
            lim = p.max_offset_m
            _integrate(st, acc, dt_s, p.max_rate_m_per_s, -lim - x_r, lim - x_r)
            st.df_prev = df
        self.z_offset_m = x_r + st.e
        return self.z_offset_m


class AdaptiveImpedance:
    """Eqs. (20)-(27) with the Jung-Hsia-Bonitz form of Eq. (26); `step` returns the Z offset."""

    def __init__(self, p: AdaptiveImpedanceParams, period_s: float | None = None) -> None:
        """`period_s`: the control period (s), checked against Eq. (40) now; None: at `step`."""
        self.p = p
        self.state = ImpedanceState()
        self.z_offset_m = 0.0
        self._checked_dt: float | None = None
        if period_s is not None:
            self._check(period_s)

    def _check(self, dt_s: float) -> None:
        """Eq. (40) at period `dt_s` (s); raises ImpedanceError outside it."""
        p = self.p
        bound = eta_bound(p.damping_n_s_per_m, p.mass_kg, dt_s)
        if not p.eta < bound:
            raise ImpedanceError(
                f"adaptive impedance at period {dt_s} s: eta = {p.eta} violates Eq. (40), "
                f"0 < eta < b*lambda/(b*lambda + m) = {bound:.6g}"
            )
        self._checked_dt = dt_s

    def reset(self, e0_m: float = 0.0) -> None:
        self.state = ImpedanceState(e=e0_m)
        self.z_offset_m = e0_m

    def step(self, f_meas: float, f_target: float, dt_s: float, *, hold: bool = False) -> float:
        """Z offset (m, up) from the measured and target support forces (N) over dt_s s;
        hold: struts saturated, e and w are kept (module doc)."""
        p, st = self.p, self.state
        if dt_s != self._checked_dt:
            self._check(dt_s)
        df = f_meas - f_target
        if hold:
            st.e_dot = 0.0
            if df == df:
                st.df_prev = df
        elif df == df:
            b = p.damping_n_s_per_m
            dw = -p.eta * st.df_prev / b  # η (F_r - F)(n-1) / b
            # anti-windup: at a stroke limit w may only grow in the direction that leads back
            # out of it (a larger w drives e down)
            lim = p.max_offset_m
            at = 1 if st.e >= lim else -1 if st.e <= -lim else 0
            if at == 0 or dw * at > 0:
                st.w += dw
            acc = (df - b * (st.e_dot + st.w)) / p.mass_kg
            _integrate(st, acc, dt_s, p.max_rate_m_per_s, -lim, lim)
            st.df_prev = df
        self.z_offset_m = st.e
        return self.z_offset_m
