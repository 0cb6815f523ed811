"""The inner loop: model predictive control of the plate pose with strut forces (paper Eq. 13).

Condensed Δu formulation over the discrete LTV model that the caller re-linearises every cycle
(any object with `Ad` (nx,nx), `Bd` (nx,6), `cd` (nx,): x+ = Ad x + Bd u + cd, y = x[:6], Eqs.
11-12). Inputs u are the six strut force commands in N; outputs y the pose (m, rad) in frame A.
The state size nx is fixed at construction: 12 for Eq. (11)'s [p, ε, v, ω], 18 when the caller
appends the drives' six actual forces (firmware/model.py `with_actuator_lag`); the MPC only needs
the outputs to come first.

Decision z = [Δu_0 … Δu_{Nc-1}, σ]; inputs are held after the control horizon
(u_i = u_{Nc-1} for i ≥ Nc). With u_i = u_prev + Σ_{j≤i} Δu_j the predicted outputs are

    Y = [y_1 … y_Np] = Y_free + Θ ΔU,   Y_free = Ψ x0 + Φ(u_prev, cd)
    y_free,i = C (Ad^i x0 + Σ_{k<i} Ad^k (Bd u_prev + cd)),   Θ_(i,m) = C S_{i-m},
    S_n = Σ_{k<n} Ad^k Bd   (response to a unit input step held for n samples; S_n = 0 for n ≤ 0)

and the QP solved each cycle is (Eq. 13)

    min  Σ_{i=1..Np} |y_i - y_r,i|²_Q + Σ_{i=0..Nc-1} |Δu_i|²_R + ρ σ²
    s.t. u_min ≤ u_i ≤ u_max,  Δu_min ≤ Δu_i ≤ Δu_max          (i = 0 … Nc-1)
         y_min - σ ≤ y_i ≤ y_max + σ                            (i = 1 … Np),   σ ≥ 0.

Deviations from the printed Eq. (13), all evident intent:
- "the slack factor σ ≥ 0 can ensure that the optimization problem remains *infeasible*" is a typo
  for *feasible*: σ softens only the output (workspace) limits, so a state already outside them
  never makes the QP infeasible. Input and Δu limits stay hard (they are physical).
- The output sum runs over i = 1..Np (y_0 is measured, it cannot be changed); the Δu sum over
  i = 0..Nc-1 (the Nc decision increments).
- Known disturbance: the measured external wrench at the wheel is already inside `cd` (the caller
  builds the model with it), so the MPC simply predicts with it; nothing else is estimated here.

Numerics (a lean, well-scaled QP; piqp's dense interior-point solver, set up once):
- Variables are scaled: Δu by the Δu limit (so |ζ| ≤ 1 on the box); the cost is divided by the
  largest diagonal entry of its Δu block (κ), and σ is scaled so that its diagonal entry is 1
  too, so P is O(1) whatever the units of Q, R and ρ.
- u_0 = u_prev + Δu_0, so the u-limit of step 0 is folded into the box on Δu_0; only steps
  1 … Nc-1 need general rows (Nc = 1: none). Output rows are one-sided (upper and lower).
- Two QPs of fixed size are set up at construction: "lean" (Δu only, box + input rows) and
  "full" (adds σ and the 12·Np soft output rows). Each cycle a reachability test over the hard
  box decides: if no point of the box can bring any y_i to a limit, σ = 0 at the optimum and the
  lean QP has exactly the same solution, so it is solved; otherwise the full one. Away from the
  workspace limits (the normal case) piqp is ~5x faster (measured: docs/controllers.md).

Fallback: a solve whose status is not `solved` (or any non-finite input or output) never reaches
the actuators as a solution. The command is then the next input of the last solved plan (the
receding-horizon shift; held at u_{Nc-1} once the plan is used up), clipped into the input box and
the Δu box around u_prev; with no plan yet, u_prev clipped into the input box. It is counted in
`counters["fallbacks"]` and flagged in the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import piqp

from firmware.kernels import condense as kc
from hal.config import Table
from hal.errors import ConfigError

NX = 12
NU = 6
NY = 6

_STATUS_NAMES = {
    piqp.PIQP_SOLVED: "solved",
    piqp.PIQP_MAX_ITER_REACHED: "max_iter_reached",
    piqp.PIQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    piqp.PIQP_DUAL_INFEASIBLE: "dual_infeasible",
    piqp.PIQP_NUMERICS: "numerics",
    piqp.PIQP_UNSOLVED: "unsolved",
    piqp.PIQP_INVALID_SETTINGS: "invalid_settings",
}
STATUS_NAMES = (*_STATUS_NAMES.values(), "invalid_input", "non_finite_solution")
"""Every status a solve can report ("invalid_input": NaN or bad shape in the model or inputs)."""


class DiscreteModelLike(Protocol):
    """What the MPC needs of firmware.model.DiscreteModel: x+ = Ad x + Bd u + cd."""

    Ad: np.ndarray
    Bd: np.ndarray
    cd: np.ndarray


def _f64(a: np.ndarray) -> np.ndarray:
    """`a` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _fail(t: Table | None, key: str, problem: str) -> ConfigError:
    if t is not None:
        return t.error(key, problem)
    return ConfigError(f"MpcParams: '{key}' {problem}")


@dataclass(frozen=True)
class MpcParams:
    """MPC tuning (`[mpc]` in firmware/params.toml).

    np, nc: prediction and control horizons (samples), nc < np (paper: Np = 5, Nc = 2).
    q_diag: output weights (x, y, z in m⁻², roll, pitch, yaw in rad⁻²).
    qv_diag: twist-error weights (v in (m/s)⁻², ω in (rad/s)⁻²); all zero = Eq. (13) as printed
        (outputs = pose only). Any positive entry makes the twist an output too (deviation,
        docs/controllers.md): y = x[:12], y_ref (np, 12).
    r_diag: Δu weights per strut, N⁻², at the period `r_period_s`; a model with `dt_s` = T uses
        R = r_diag · (T / r_period_s)^r_period_exponent (models without `dt_s`: r_diag as is).
        Θ grows like T² (T³ while T is short against the drives' lag), so "the same poles"
        would ask for 4 or more; but the horizon Np·T shrinks with T too and sensor noise does not,
        and the measured trade-off (docs/controllers.md) is a smaller exponent.
    rho: slack weight, m⁻² (σ is in m or rad).
    u_min_n/u_max_n: strut force limits, N (paper ±700 N).   du_min_n/du_max_n: N per sample.
    y_min/y_max: pose workspace limits (m, rad), softened by σ.
    max_iter, eps_abs, eps_rel: piqp settings.
    body_mass_kg, body_inertia_kgm2, body_base_z_m, body_share: the body under the legs' bases
        as the prediction model sees it (firmware/model.py `BaseBody`; used on the robot only,
        the rig's base is the ground: `LegController(free_base=False)`); body_share = 0: the
        paper's inertial base.
    """

    np: int = 5
    nc: int = 2
    q_diag: tuple[float, ...] = (1e6, 1e6, 1e6, 1e5, 1e5, 1e5)
    qv_diag: tuple[float, ...] = (0.0,) * 6
    r_diag: tuple[float, ...] = (1e-6,) * 6
    r_period_s: float = 0.5e-3
    r_period_exponent: float = 2.5
    rho: float = 1e8
    u_min_n: float = -700.0
    u_max_n: float = 700.0
    du_min_n: float = -700.0
    du_max_n: float = 700.0
    y_min: tuple[float, ...] = (-0.2, -0.2, -1.2, -0.35, -0.35, -0.35)
    y_max: tuple[float, ...] = (0.2, 0.2, -0.75, 0.35, 0.35, 0.35)
    max_iter: int = 50
    eps_abs: float = 1e-7
    eps_rel: float = 1e-8
    body_mass_kg: float = 227.1
    body_inertia_kgm2: tuple[float, ...] = (14.43, 29.57, 39.37)
    body_base_z_m: float = -0.175
    body_share: float = 4.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, t: Table | None = None) -> None:
        """Cross-field checks; with `t` the error names the file's dotted key."""
        if not 1 <= self.nc < self.np:
            raise _fail(t, "nc", f"must satisfy 1 <= nc < np (got nc={self.nc}, np={self.np})")
        for name in ("q_diag", "qv_diag", "r_diag", "y_min", "y_max"):
            v = getattr(self, name)
            if len(v) != 6 or not all(math.isfinite(x) for x in v):
                raise _fail(t, name, f"must be 6 finite numbers (got {v!r})")
        if any(q < 0 for q in self.q_diag):
            raise _fail(t, "q_diag", "must not be negative")
        if any(q < 0 for q in self.qv_diag):
            raise _fail(t, "qv_diag", "must not be negative")
        if any(r <= 0 for r in self.r_diag):
            raise _fail(t, "r_diag", "must be positive (P must be positive definite)")
        if not self.r_period_s > 0:
            raise _fail(t, "r_period_s", f"must be positive (got {self.r_period_s})")
        if not self.rho > 0:
            raise _fail(t, "rho", f"must be positive (got {self.rho})")
        if not self.u_min_n < self.u_max_n:
            raise _fail(t, "u_max_n", f"must exceed u_min_n (got {self.u_min_n}..{self.u_max_n})")
        if not self.du_min_n < 0 < self.du_max_n:
            raise _fail(t, "du_max_n", "du_min_n < 0 < du_max_n is required (Δu = 0 allowed)")
        if any(lo >= hi for lo, hi in zip(self.y_min, self.y_max, strict=True)):
            raise _fail(t, "y_max", "must exceed y_min element-wise")
        if self.max_iter < 1:
            raise _fail(t, "max_iter", "must be at least 1")
        if not (self.eps_abs > 0 and self.eps_rel >= 0):
            raise _fail(t, "eps_abs", "eps_abs must be positive and eps_rel >= 0")
        if not self.body_mass_kg > 0:
            raise _fail(t, "body_mass_kg", f"must be positive (got {self.body_mass_kg})")
        if len(self.body_inertia_kgm2) != 3 or not all(i > 0 for i in self.body_inertia_kgm2):
            raise _fail(t, "body_inertia_kgm2", "must be 3 positive numbers")
        if not self.body_share >= 0:
            raise _fail(t, "body_share", f"must not be negative (got {self.body_share})")

    @classmethod
    def from_table(cls, t: Table, *, force_limit_n: float) -> MpcParams:
        """Parse and validate `[mpc]`; every problem names the file and dotted key.

        force_limit_n: the hardware's strut force limit (N, `[drives]`): u within ±it."""
        vals = dict(
            np=t.int("np", "samples", min=2, max=100),
            nc=t.int("nc", "samples", min=1, max=99),
            q_diag=t.floats("q_diag", "m^-2|rad^-2", length=6, nonneg=True),
            qv_diag=t.floats("qv_diag", "(m/s)^-2|(rad/s)^-2", length=6, nonneg=True),
            r_diag=t.floats("r_diag", "N^-2", length=6, positive=True),
            r_period_s=t.float("r_period_s", "s", positive=True),
            r_period_exponent=t.float("r_period_exponent", "-", min=0.0, max=8.0),
            rho=t.float("rho", "m^-2", positive=True),
            u_min_n=-float(force_limit_n),
            u_max_n=float(force_limit_n),
            du_min_n=t.float("du_min_n", "N/sample"),
            du_max_n=t.float("du_max_n", "N/sample"),
            y_min=t.floats("y_min", "m|rad", length=6),
            y_max=t.floats("y_max", "m|rad", length=6),
            max_iter=t.int("max_iter", min=1, max=10000),
            eps_abs=t.float("eps_abs", "-", positive=True),
            eps_rel=t.float("eps_rel", "-", nonneg=True),
            body_mass_kg=t.float("body_mass_kg", "kg", positive=True),
            body_inertia_kgm2=t.floats("body_inertia_kgm2", "kg m^2", length=3, positive=True),
            body_base_z_m=t.float("body_base_z_m", "m"),
            body_share=t.float("body_share", "-", min=0.0, max=16.0),
        )
        t.done()
        p = object.__new__(cls)
        for k, v in vals.items():
            object.__setattr__(p, k, v)
        p.validate(t)
        return p


@dataclass(slots=True)
class MpcResult:
    """One solve. u (6,) N is what goes to the actuators (the fallback's when `fallback`).

    status: piqp status name (or "invalid_input"/"non_finite_solution"); iterations: piqp
    iterations; solve_time_s: piqp's own run time, s (telemetry only, never used in control);
    cost: Eq. 13's value at the solution (nan on failure); slack: σ in m/rad (0 if not solved).
    """

    u: np.ndarray
    ok: bool
    status: str
    iterations: int
    solve_time_s: float
    cost: float
    slack: float
    fallback: bool


@dataclass(frozen=True, eq=False)
class CondensedQp:
    """Copy of the full QP (scaled variables ζ; z = scale * ζ = [Δu_0 … Δu_{Nc-1} N, σ m|rad]).

    Eq. 13's cost = cost_scale * (½ ζᵀ P ζ + cᵀ ζ) + const; G ζ in [h_l, h_u]; ζ in [x_l, x_u].
    uses_full: whether `solve` would use the full QP (else the lean one: same solution, σ = 0).
    """

    P: np.ndarray
    c: np.ndarray
    const: float
    cost_scale: float
    scale: np.ndarray
    G: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    y_free: np.ndarray = field(repr=False)
    theta: np.ndarray = field(repr=False)
    uses_full: bool = True


class _DenseQp:
    """One piqp DenseSolver of fixed size with its own F-contiguous buffers (set up once)."""

    def __init__(self, n: int, ng: int, p: MpcParams, *, fixed_g: bool = False) -> None:
        # fixed_g: G never changes after its first update (the lean QP's input rows, filled in
        # after set-up): passed to piqp once, then kept there
        self._fixed_g = fixed_g
        self._g_sent = False
        self.P = np.zeros((n, n), order="F")
        self.c = np.zeros(n)
        self.G = np.zeros((ng, n), order="F") if ng else None
        self.h_l = np.full(ng, -1.0) if ng else None
        self.h_u = np.full(ng, 1.0) if ng else None
        self.x_l = np.full(n, -1.0)
        self.x_u = np.full(n, 1.0)
        self.x = np.zeros(n)
        self.solver = piqp.DenseSolver()
        s = self.solver.settings
        s.max_iter = p.max_iter
        s.eps_abs = p.eps_abs
        s.eps_rel = p.eps_rel
        s.compute_timings = True
        s.verbose = False
        np.fill_diagonal(self.P, 1.0)
        self.solver.setup(
            self.P, self.c, None, None, self.G, self.h_l, self.h_u, self.x_l, self.x_u
        )

    def solve(self) -> tuple[str, np.ndarray, int, float]:
        """(status name, scaled solution, iterations, piqp run time s)."""
        sol = self.solver
        # positional (P, c, A, b, G, h_l, h_u, x_l, x_u): pybind11 matches no keyword names
        if self._g_sent:
            sol.update(self.P, self.c, None, None, None, self.h_l, self.h_u, self.x_l, self.x_u)
        else:
            sol.update(self.P, self.c, None, None, self.G, self.h_l, self.h_u, self.x_l,
                       self.x_u)
            self._g_sent = self._fixed_g
        status = sol.solve()
        r = sol.result
        info = r.info
        self.x[:] = r.x  # r.x is a view into piqp's memory, overwritten by the next solve
        return _STATUS_NAMES.get(status, "unsolved"), self.x, int(info.iter), float(info.run_time)


class Mpc:
    """Eq. (13) as a dense QP; piqp set up once at construction, updated each cycle."""

    def __init__(self, p: MpcParams, nx: int = NX, *, compiled: bool = True) -> None:
        # compiled: condense with firmware/kernels/condense.py (else the numpy reference below,
        # which the kernel tests hold it to)
        self._compiled = compiled
        # outputs: the pose (Eq. 12), plus the twist when it is weighted (p.qv_diag)
        self.ny = ny = 2 * NY if any(q > 0 for q in p.qv_diag) else NY
        if nx < ny:
            raise ValueError(f"the state must contain the {ny} outputs first (got nx={nx})")
        self.p = p
        self.nx = nx
        n_p, n_c = p.np, p.nc
        self._nzu = nzu = NU * n_c
        self._nyr = nyr = ny * n_p
        self._nr = nr = NU * (n_c - 1)
        self._u_min = np.full(NU, p.u_min_n)
        self._u_max = np.full(NU, p.u_max_n)
        self._du_min = np.full(NU, p.du_min_n)
        self._du_max = np.full(NU, p.du_max_n)
        self._su = su = float(max(-p.du_min_n, p.du_max_n))  # Δu scale: |ζ| ≤ 1 on the box
        self._inv_su = 1.0 / su
        self._su_vec = np.full(nzu, su)
        q_all = np.concatenate([p.q_diag, p.qv_diag])[:ny]
        sqrt_2q = np.sqrt(2.0 * np.tile(q_all, n_p))
        self._sqrt_2q = sqrt_2q
        self._th_w_col = (sqrt_2q * su)[:, None]
        self._diag = (np.arange(nzu), np.arange(nzu))
        self._r2_ref = 2.0 * np.tile(np.asarray(p.r_diag, float), n_c) * su**2
        self._r2 = self._r2_ref.copy()
        self._r_dt = p.r_period_s
        # workspace limits on the pose only: the twist rows get bounds that are never reached
        free = np.full(ny - NY, 1e3)  # a bound no twist reaches (piqp warns on ±inf rows)
        y_min = np.tile(np.concatenate([p.y_min, -free]), n_p)
        y_max = np.tile(np.concatenate([p.y_max, free]), n_p)
        self._y_min, self._y_max = y_min, y_max
        mid = 0.5 * np.add(p.y_min, p.y_max)
        self._y_mid = np.tile(np.concatenate([mid, np.zeros(ny - NY)]), n_p)
        self._y_half = np.tile(np.concatenate([0.5 * np.subtract(p.y_max, p.y_min), free]), n_p)
        # free state and step responses in one product per step (drift and input as constants):
        # Z_i = [[x_i, S_i], [1, 0], [0, I]],  Z_{i+1} = [[Ad, Bd u_prev + cd, Bd], [0, 1, 0],
        # [0, 0, I]] Z_i, so x_i is the free response and S_i = Σ_{k<i} Ad^k Bd (S_0 = 0)
        na = nx + 1 + NU
        self._Z = np.zeros((n_p + 1, na, 1 + NU))
        self._Z[:, nx, 0] = 1.0
        self._Z[:, nx + 1 :, 1:] = np.eye(NU)
        self._A_aug = np.zeros((na, na))
        self._A_aug[nx:, nx:] = np.eye(1 + NU)
        # Θ block (i, m) = C S_{i-m} (S_0 = 0 for i ≤ m) and y_free,i = C x_i, gathered from Z
        r, c = np.meshgrid(np.arange(nyr), np.arange(nzu), indexing="ij")
        blk = np.maximum(r // ny + 1 - c // NU, 0)
        self._theta_idx = (blk * na + r % ny) * (1 + NU) + 1 + c % NU
        self._yfree_idx = ((np.arange(nyr) // ny + 1) * na + np.arange(nyr) % ny) * (1 + NU)
        self._e = np.zeros(nyr)
        # two fixed-size QPs, both set up once: "lean" (box + input rows; used when no output row
        # can be active, then σ = 0 exactly) and "full" (adds the soft output rows and σ)
        self._lean = _DenseQp(nzu, nr, p, fixed_g=True)
        self._full = _DenseQp(nzu + 1, nr + 2 * nyr, p)
        steps = np.arange(2, n_c + 1, dtype=float)[:, None]  # row k-1 bounds Σ_{j≤k} Δu_j
        self._span_lo = steps * (p.du_min_n / su)
        self._span_hi = steps * (p.du_max_n / su)
        self._umin_s = self._u_min / su
        self._umax_s = self._u_max / su
        self._dumin_s = p.du_min_n / su
        self._dumax_s = p.du_max_n / su
        self._span_lo_1d = np.ascontiguousarray(self._span_lo[:, 0])
        self._span_hi_1d = np.ascontiguousarray(self._span_hi[:, 0])
        self._empty = np.zeros(0)
        # the compiled condensing's constants and one flat workspace (mpc kernels' layout);
        # Θ and y_free are views into it, so `build_qp` and the reference see the same arrays
        self._sc = np.array([su, self._dumin_s, self._dumax_s, p.rho])
        mv = np.zeros((10, nyr))
        mv[0], mv[1], mv[2], mv[3], mv[4] = sqrt_2q, self._y_mid, self._y_half, y_min, y_max
        mv[5, :nzu] = self._r2
        mv[6, :NU], mv[7, :NU] = self._umin_s, self._umax_s
        mv[8, : n_c - 1], mv[9, : n_c - 1] = self._span_lo_1d, self._span_hi_1d
        self._mv = mv
        # the rows are the arrays themselves (one copy of each limit, shared by both paths)
        self._sqrt_2q, self._y_mid, self._y_half, self._y_min, self._y_max = mv[:5]
        self._r2_set = self._r2
        nz = (n_p + 1) * nx * (1 + NU)
        self._ws = np.zeros(nz + 2 * nyr * nzu + 2 * nyr)
        self._theta = self._ws[nz : nz + nyr * nzu].reshape(nyr, nzu)
        self._yfree = self._ws[nz + nyr * nzu : nz + nyr * nzu + nyr]
        lean = self._lean
        self._condense_args = (
            self._sc, self._mv, self._ws, lean.P, lean.c, lean.x_l, lean.x_u,
            lean.h_l if nr else self._empty, lean.h_u if nr else self._empty, self._full.P,
            self._full.c, self._full.G, self._full.x_l, self._full.x_u, self._full.h_l,
            self._full.h_u)
        for qp in (self._lean, self._full):
            qp.x_l[:nzu] = self._dumin_s
            qp.x_u[:nzu] = self._dumax_s
            for k in range(1, n_c):
                for j in range(k + 1):
                    qp.G[NU * (k - 1) : NU * k, NU * j : NU * (j + 1)] = np.eye(NU)
        full = self._full
        full.G[nr : nr + nyr, -1] = -1.0  # y_i - σ ≤ y_max   (rows in units of σ's scale)
        full.G[nr + nyr :, -1] = 1.0  # y_i + σ ≥ y_min
        full.h_l[nr : nr + nyr] = -np.inf
        full.h_u[nr + nyr :] = np.inf
        full.x_l[-1] = 0.0
        full.x_u[-1] = np.inf
        self._kappa = 1.0
        self._const = 0.0
        self._use_full = False
        self._plan = np.zeros((n_c, NU))
        self._plan_new = np.zeros((n_c, NU))
        self._have_plan = False
        self._since_plan = 0
        self.counters: dict[str, int] = {"solves": 0, "fallbacks": 0, "full_qp": 0}
        for name in STATUS_NAMES:
            self.counters[name] = 0

    # -- condensing -----------------------------------------------------------------------------
    def _build(
        self, model: DiscreteModelLike, x0: np.ndarray, y_ref: np.ndarray, u_prev: np.ndarray
    ) -> bool:
        """Fill this cycle's QP with the compiled kernels (same numbers as `_build_ref`)."""
        if not self._compiled:
            return self._build_ref(model, x0, y_ref, u_prev)
        p = self.p
        nx = self.nx
        Ad, Bd, cd = model.Ad, model.Bd, model.cd
        # the kernels index without bounds checks: shapes are checked here, once
        if (Ad.shape != (nx, nx) or Bd.shape != (nx, NU) or cd.shape != (nx,)
                or x0.shape != (nx,) or y_ref.shape != (p.np, self.ny)):
            raise ValueError("MPC inputs of the wrong shape")
        dt = getattr(model, "dt_s", None)
        if dt is not None and dt != self._r_dt:
            self._r_dt = dt
            self._r2 = self._r2_ref * (dt / p.r_period_s) ** p.r_period_exponent
        if self._r2_set is not self._r2:  # the period changed R (rare): refresh its row
            self._mv[5, : self._nzu] = self._r2
            self._r2_set = self._r2
        lean, full_qp = self._lean, self._full
        const, full, kappa, ups, s_sig = kc.condense_into(
            _f64(Ad), _f64(Bd), _f64(cd), _f64(x0), _f64(u_prev), _f64(y_ref).reshape(-1),
            self.ny, self._sc, self._mv, self._ws, lean.P, lean.c, lean.x_l, lean.x_u,
            lean.h_l if self._nr else self._empty, lean.h_u if self._nr else self._empty,
            full_qp.P, full_qp.c, full_qp.G, full_qp.x_l, full_qp.x_u, full_qp.h_l, full_qp.h_u)
        self._const = const
        self._use_full = full
        self._kappa = kappa
        if full:
            self._s_sigma = s_sig
        return math.isfinite(kappa + const + ups)

    def _build_ref(
        self, model: DiscreteModelLike, x0: np.ndarray, y_ref: np.ndarray, u_prev: np.ndarray
    ) -> bool:
        """Fill this cycle's QP (scaled; module docstring). False if any input is not finite.

        The numpy reference of the compiled `_build`.
        """
        p = self.p
        n_p, nzu, nr = p.np, self._nzu, self._nr
        dt = getattr(model, "dt_s", None)
        if dt is not None and dt != self._r_dt:
            self._r_dt = dt
            self._r2 = self._r2_ref * (dt / p.r_period_s) ** p.r_period_exponent
        Z, A, nx = self._Z, self._A_aug, self.nx
        Bd = model.Bd
        A[:nx, :nx] = model.Ad
        np.matmul(Bd, u_prev, out=A[:nx, nx])
        A[:nx, nx] += model.cd
        A[:nx, nx + 1 :] = Bd
        Z[0, :nx, 0] = x0
        for i in range(n_p):
            np.matmul(A, Z[i], out=Z[i + 1])
        yfree, theta = self._yfree, self._theta
        np.take(Z, self._yfree_idx, out=yfree)
        np.take(Z, self._theta_idx, out=theta)
        # cost: J = ||√Q (e + Θ su ζ)||² + Σ Δuᵀ R Δu = κ (½ ζᵀ P ζ + cᵀ ζ) + const
        th_w = theta * self._th_w_col
        e = self._e
        np.subtract(yfree, y_ref.reshape(-1), out=e)
        ew = e * self._sqrt_2q
        self._const = 0.5 * float(ew @ ew)
        # σ = 0 is optimal, and the lean QP exact, unless some y_i can reach a limit from the box
        # (|ζ| ≤ 1 bounds every Δu; conservative, so a "maybe" just takes the full QP)
        reach = np.abs(theta) @ self._su_vec
        d = yfree - self._y_mid
        np.abs(d, out=d)
        d += reach
        self._use_full = full = bool((d > self._y_half).any())
        qp = self._full if full else self._lean
        P = qp.P
        Puu = P[:nzu, :nzu] if full else P
        np.matmul(th_w.T, th_w, out=Puu)
        Puu[self._diag] += self._r2
        kappa = float(Puu.diagonal().max())
        self._kappa = kappa
        inv_k = 1.0 / kappa
        Puu *= inv_k
        cu = qp.c[:nzu]
        np.matmul(th_w.T, ew, out=cu)
        cu *= inv_k
        # box: Δu limits; step 0's input limit folded in (u_0 = u_prev + Δu_0), clipped into the
        # Δu box so an out-of-limits u_prev moves back as fast as Δu allows instead of infeasible
        ups = u_prev * self._inv_su
        lo = self._umin_s - ups
        hi = self._umax_s - ups
        xl, xu = qp.x_l[:NU], qp.x_u[:NU]
        np.minimum(np.maximum(lo, self._dumin_s), self._dumax_s, out=xl)
        np.minimum(np.maximum(hi, self._dumin_s), self._dumax_s, out=xu)
        if nr:
            hl = qp.h_l[:nr].reshape(p.nc - 1, NU)
            hu = qp.h_u[:nr].reshape(p.nc - 1, NU)
            np.minimum(np.maximum(lo, self._span_lo), self._span_hi, out=hl)
            np.minimum(np.maximum(hi, self._span_lo), self._span_hi, out=hu)
        if full:
            self._fill_output_rows(qp, inv_k)
        return math.isfinite(kappa + self._const + float(ups.sum()))

    def _fill_output_rows(self, qp: _DenseQp, inv_k: float) -> None:
        """σ's cost entry and the 12·Np soft output rows, in units of s_σ (so P_σσ = 1)."""
        nzu, nr, ny = self._nzu, self._nr, self._nyr
        s_sig = math.sqrt(self._kappa / (2.0 * self.p.rho))
        self._s_sigma = s_sig
        qp.P[-1, -1] = 1.0  # 2 ρ s_σ² / κ
        g_y = self._theta * (self._su / s_sig)
        qp.G[nr : nr + ny, :nzu] = g_y
        qp.G[nr + ny :, :nzu] = g_y
        qp.h_u[nr : nr + ny] = (self._y_max - self._yfree) / s_sig
        qp.h_l[nr + ny :] = (self._y_min - self._yfree) / s_sig

    def build_qp(
        self, model: DiscreteModelLike, x0: np.ndarray, y_ref: np.ndarray, u_prev: np.ndarray
    ) -> CondensedQp:
        """The QP `solve` would hand to piqp for these inputs (copies; for tests and tools).

        Always in the full form (with σ), whichever of the two QPs `solve` would use.
        """
        u_prev = np.asarray(u_prev, float)
        self._build(model, np.asarray(x0, float), np.asarray(y_ref, float), u_prev)
        lean, full = self._lean, self._full
        if not self._use_full:  # the full QP from the lean one (same numbers, plus σ's rows)
            nzu, nr = self._nzu, self._nr
            full.P[:nzu, :nzu] = lean.P
            full.c[:nzu] = lean.c
            full.x_l[:nzu], full.x_u[:nzu] = lean.x_l, lean.x_u
            if nr:
                full.h_l[:nr], full.h_u[:nr] = lean.h_l, lean.h_u
            self._fill_output_rows(full, 1.0 / self._kappa)
        q = full
        scale = np.concatenate([np.full(self._nzu, self._su), [self._s_sigma]])
        return CondensedQp(
            P=q.P.copy(), c=q.c.copy(), const=self._const, cost_scale=self._kappa, scale=scale,
            G=q.G.copy(), h_l=q.h_l.copy(), h_u=q.h_u.copy(), x_l=q.x_l.copy(),
            x_u=q.x_u.copy(), y_free=self._yfree.copy(), theta=self._theta.copy(),
            uses_full=self._use_full,
        )

    # -- solve ------------------------------------------------------------------------------------
    def solve(
        self, model: DiscreteModelLike, x0: np.ndarray, y_ref: np.ndarray, u_prev: np.ndarray
    ) -> MpcResult:
        """One cycle: x0 (nx,) state, y_ref (np, ny) references for y_1..y_Np, u_prev (6,) N.

        Returns the first input of the optimal plan, or the documented fallback (module docstring).
        No I/O, no clock (piqp's own timer only feeds `solve_time_s`).
        """
        self.counters["solves"] += 1
        u_prev = np.asarray(u_prev, dtype=float)
        try:
            ok = u_prev.shape == (NU,) and self._build(model, x0, y_ref, u_prev)
        except (AttributeError, ValueError, TypeError):  # not a model, or wrong shapes
            ok = False
        return self._solve_built(u_prev, ok)

    def use_period(self, dt_s: float) -> None:
        """R for models over `dt_s` s (`MpcParams.r_diag`), as `solve` sets it from a model's
        `dt_s`: for callers that fill the QP themselves (`solve_condensed`)."""
        p = self.p
        if dt_s != self._r_dt:
            self._r_dt = dt_s
            self._r2 = self._r2_ref * (dt_s / p.r_period_s) ** p.r_period_exponent
        if self._r2_set is not self._r2:
            self._mv[5, : self._nzu] = self._r2
            self._r2_set = self._r2

    @property
    def condense_args(self) -> tuple[np.ndarray, ...]:
        """The QP data buffers of `kernels.condense.condense_into` after its `ny` argument (sc
        … fhu), for a caller that condenses inside its own kernel (firmware/kernels/control.py);
        then `solve_condensed` solves what it filled."""
        return self._condense_args

    def solve_condensed(self, u_prev: np.ndarray, pre: np.ndarray) -> MpcResult:
        """`solve` for a QP already filled through `condense_args` (after `use_period`).

        u_prev (6,) N float64, the previous command the QP was condensed with; pre: what the
        condensing returned, [.., const, full (0|1), κ, Σ u_prev/su, s_σ] (control.PRE_OUT).
        """
        self.counters["solves"] += 1
        _, const, full, kappa, ups, s_sig = pre.tolist()
        self._const = const
        self._use_full = full = full != 0.0
        self._kappa = kappa
        if full:
            self._s_sigma = s_sig
        return self._solve_built(u_prev, math.isfinite(kappa + const + ups))

    def _solve_built(self, u_prev: np.ndarray, ok: bool) -> MpcResult:
        """piqp on the QP of this cycle (filled, `ok` if its data are finite), the plan, or the
        fallback (module docstring)."""
        if not ok:
            return self._fallback(u_prev, "invalid_input", 0, 0.0)
        full = self._use_full
        if full:
            self.counters["full_qp"] += 1
        name, zs, iters, run_time = (self._full if full else self._lean).solve()
        if name != "solved":
            return self._fallback(u_prev, name, iters, run_time)
        # the objective from ζ (piqp's primal_obj is reported in its own equilibrated scaling);
        # it is also the finiteness check of the whole solution
        qp = self._full if full else self._lean
        plan = self._plan_new  # the last plan stays intact for a fallback until this one is good
        if self._compiled:
            obj = kc.finish_into(zs, qp.P, qp.c, self._su, _f64(u_prev), self._u_min,
                                 self._u_max, plan)
        else:
            obj = self._finish_ref(zs, qp, u_prev, plan)
        if not math.isfinite(obj):
            return self._fallback(u_prev, "non_finite_solution", iters, run_time)
        self.counters["solved"] += 1
        self._plan, self._plan_new = plan, self._plan
        self._have_plan = True
        self._since_plan = 0
        slack = max(float(zs[-1]) * self._s_sigma, 0.0) if full else 0.0
        return MpcResult(
            u=plan[0].copy(), ok=True, status="solved", iterations=iters, solve_time_s=run_time,
            cost=self._kappa * obj + self._const, slack=slack, fallback=False,
        )

    def _finish_ref(self, zs: np.ndarray, qp: _DenseQp, u_prev: np.ndarray,
                    plan: np.ndarray) -> float:
        """Numpy reference of `kernels.condense.finish_into`: the objective, the plan."""
        obj = 0.5 * float(zs @ (qp.P @ zs)) + float(qp.c @ zs)
        np.cumsum(zs[: self._nzu].reshape(self.p.nc, NU), axis=0, out=plan)
        plan *= self._su
        plan += u_prev
        # piqp meets the box to its tolerance: clip so that rounding never leaves the limits
        np.maximum(plan, self._u_min, out=plan)
        np.minimum(plan, self._u_max, out=plan)
        return obj

    def plan(self) -> np.ndarray:
        """(nc, 6) inputs of the last solved plan, N (zeros before the first success)."""
        return self._plan.copy()

    def reset(self) -> None:
        """Forget the last plan (counters are kept: they are run totals)."""
        self._plan[:] = 0.0
        self._have_plan = False
        self._since_plan = 0

    def _fallback(self, u_prev: np.ndarray, status: str, iters: int, run_time: float) -> MpcResult:
        self.counters[status] += 1
        self.counters["fallbacks"] += 1
        prev_ok = u_prev.shape == (NU,) and bool(np.isfinite(u_prev).all())
        if self._have_plan:
            self._since_plan += 1
            u = self._plan[min(self._since_plan, self.p.nc - 1)].copy()
        else:
            u = u_prev.copy() if prev_ok else np.zeros(NU)
        if prev_ok:
            np.clip(u, u_prev + self._du_min, u_prev + self._du_max, out=u)
        np.clip(u, self._u_min, self._u_max, out=u)
        return MpcResult(
            u=u, ok=False, status=status, iterations=iters, solve_time_s=run_time,
            cost=math.nan, slack=0.0, fallback=True,
        )
