"""The linear time-varying prediction model of paper Eqs. (11)-(12), continuous and discrete.

State x = [p, euler, v, omega] (12: m, rad, m/s, rad/s, all in A), input u = f (6 strut forces,
N), output y = [p, euler] = C x with C = [I6 0] (Eq. 12). Frozen at the current pose and twist:

    x_dot = A x + B f + c,   A = [[0, U_p], [0, -M_p^-1 C_p]],   B = [[0], [M_p^-1 J_p]],
    U_p = blockdiag(I3, T(euler)^-1),   c = [0; M_p^-1 (w_g + w_ext)]                (Eq. 11)

Deviation from the paper: Eq. (11) folds gravity into the input, u = f + J_p^-1 G_p [0; m_p g].
We keep u = the strut forces the drives are commanded with and carry gravity (and the estimated
external wrench) in the affine term c, so input limits (+-700 N) apply to u directly.

At the linearisation point A x + B f + c equals the nonlinear Eq. (10) exactly (U_p and C_p are
evaluated there); the model's error over a horizon comes only from J_p, R, T and omega drifting.

`BaseBody` (deviation, robot only): the leg's base frame A is fixed to a body that the struts'
reaction moves, so the plate's pose in A answers a strut force with the plate's inertia *and* the
body's share (firmware/dynamics.py `base_compliance`, Lambda^-1 at B):

    v_dot, omega_dot += s Lambda^-1 J_p (f - f_m)

s (`mpc.body_share`) scales the body's compliance (1: this leg alone on a free body; n: n legs
pushing it in phase); f_m are the strut forces measured at the linearisation, so the term is the
body's answer to the *change* of force over the horizon (the body's present motion is in the
measured relative twist already, and its supported equilibrium is not disturbed).

`with_actuator_lag` appends the drives' current loops (deviation, documented there): the state
becomes [p, euler, v, omega, f] (18) with f the six actual strut forces and u the force commands.
`discretize_with_delay` gives the hold over the period and over the dead time together (the
controller predicts its initial state over the dead time with the previous command).

`discretize` is the exact zero-order hold of (A, B, c) at a period dt: the exponential of the
augmented matrix [[A, B, c], [0, 0, 0]] dt. `expm` is scaling-and-squaring with Pade
approximants (Higham 2005, "The scaling and squaring method for the matrix exponential
revisited"), written in numpy because the firmware does not depend on scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware.dynamics import GRAVITY_A, base_compliance, gravity_wrench
from firmware.geometry import LegGeometry, PlateParams
from firmware.kinematics import jacobian
from firmware.rotation import euler_rate_matrix_inv, rotation_matrix, skew

N_STATE = 12
N_STATE_LAG = 18
N_INPUT = 6
N_OUTPUT = 6

C_OUTPUT = np.hstack([np.eye(6), np.zeros((6, 6))])
"""C of Eq. (12), (6,12): y = [p, euler]."""
C_OUTPUT.flags.writeable = False


@dataclass(frozen=True, eq=False)
class LtvModel:
    """x_dot = A x + B u + c: A (12,12) 1/s, B (12,6) per N (m/(N s^2) etc.), c (12,)."""

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray


@dataclass(frozen=True, eq=False)
class DiscreteModel:
    """x[k+1] = Ad x[k] + Bd u[k] + cd, u held constant over dt_s seconds (zero-order hold)."""

    Ad: np.ndarray
    Bd: np.ndarray
    cd: np.ndarray
    dt_s: float


@dataclass(frozen=True)
class BaseBody:
    """The body under the leg's base as the prediction sees it (`[mpc] body_*`).

    mass_kg (kg) and inertia_kgm2 (3,) about its CoM in A's axes (kg m^2): the body without the
    plates; base_z_m: A's origin below (negative) the body's CoM, m (the horizontal offsets of the
    legs are left out: they couple the plate's Z force into the body's roll and pitch, which the
    force-tracking legs' Z law owns); share: the scale s of the body's compliance (-).
    """

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    base_z_m: float
    share: float

    def compliance(self, pose: np.ndarray) -> np.ndarray:
        """s Lambda^-1 (6,6) at B's origin for the plate `pose` (m, rad) in A."""
        r = np.array([pose[0], pose[1], pose[2] + self.base_z_m], dtype=float)
        return self.share * base_compliance(self.mass_kg, self.inertia_kgm2, r)

    def consts(self) -> np.ndarray:
        """[mass, Ixx, Iyy, Izz, base_z, share] for firmware/kernels/model.py."""
        return np.array([self.mass_kg, *self.inertia_kgm2, self.base_z_m, self.share])


def continuous_model(
    geom: LegGeometry,
    plate: PlateParams,
    pose: np.ndarray,
    twist: np.ndarray,
    wrench_ext: np.ndarray | None = None,
    gravity: Sequence[float] = GRAVITY_A,
    body: BaseBody | None = None,
    strut_forces: np.ndarray | None = None,
) -> LtvModel:
    """(A, B, c) of Eq. (11) frozen at `pose` (m, rad) and `twist` (m/s, rad/s).

    wrench_ext: external wrench on the plate about B's origin in A (N, N m), e.g. the estimated
    ground force at the wheel; None for the hanging rig. body: the body's share (module
    docstring; None: the paper's inertial base) with strut_forces f_m (6,) N (None: zeros).
    """
    q = np.asarray(pose, dtype=float)
    nu = np.asarray(twist, dtype=float)
    R = rotation_matrix(q[3], q[4], q[5])
    I_A = R @ plate.inertia @ R.T
    # M_p is block diagonal; its inverse is too (no 6x6 solve)
    I_A_inv = R @ plate.inertia_inv @ R.T
    inv_m = 1.0 / plate.mass_kg

    A = np.zeros((N_STATE, N_STATE))
    A[0, 6] = A[1, 7] = A[2, 8] = 1.0
    A[3:6, 9:12] = euler_rate_matrix_inv(q[3], q[4], q[5])
    A[9:12, 9:12] = -I_A_inv @ (skew(nu[3:]) @ I_A)

    J = jacobian(geom, q, R)
    B = np.zeros((N_STATE, N_INPUT))
    B[6:9] = inv_m * J[:3]
    B[9:12] = I_A_inv @ J[3:]

    w = gravity_wrench(plate, gravity)
    if wrench_ext is not None:
        w += np.asarray(wrench_ext, dtype=float)
    c = np.zeros(N_STATE)
    c[6:9] = inv_m * w[:3]
    c[9:12] = I_A_inv @ w[3:]
    if body is not None and body.share > 0.0:
        LJ = body.compliance(q) @ J
        B[6:] += LJ
        if strut_forces is not None:
            c[6:] -= LJ @ np.asarray(strut_forces, dtype=float)
    return LtvModel(A, B, c)


def with_actuator_lag(model: LtvModel, tau_s: float, offset_n: float = 0.0) -> LtvModel:
    """Eq. (11) with the drives' first-order current loop in front of it (18 states).

    x = [p, euler, v, omega, f], u = the force commands (N):

        x_dot = [[A, B], [0, -I/tau]] x + [[0], [I/tau]] u + [c; -offset/tau]

    so f follows the command with time constant `tau_s` (s) and settles at u - offset_n (N; e.g.
    the rods' pretension, paper Table 1, which the load cells see and the command does not).
    Deviation from Eq. (11), whose input is the force itself: at the 3 ms hardware period the
    drives' lag is half a period and a model that lets forces jump makes the loop ring (measured,
    docs/controllers.md). tau_s = 0 is refused (use Eq. 11 itself).
    """
    if not (tau_s > 0.0 and math.isfinite(tau_s)):
        raise ValueError(f"tau_s must be a positive finite time constant in s (got {tau_s})")
    n, m = model.B.shape
    A = np.zeros((n + m, n + m))
    A[:n, :n] = model.A
    A[:n, n:] = model.B
    k = 1.0 / tau_s
    A[n:, n:] = -k * np.eye(m)
    B = np.zeros((n + m, m))
    B[n:] = k * np.eye(m)
    c = np.zeros(n + m)
    c[:n] = model.c
    c[n:] = -k * offset_n
    return LtvModel(A, B, c)


def discretize(model: LtvModel, dt_s: float) -> DiscreteModel:
    """Exact zero-order hold of (A, B, c) over dt_s seconds.

    expm([[A, B, c], [0, 0, 0]] dt) = [[Ad, Bd, cd], [0, I, 0], [0, 0, 1]], i.e.
    Ad = e^{A dt}, Bd = int_0^dt e^{A s} ds B, cd = int_0^dt e^{A s} ds c.
    """
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive finite period in s (got {dt_s})")
    n, m = model.B.shape
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = model.A
    aug[:n, n : n + m] = model.B
    aug[:n, n + m] = model.c
    E = expm(aug * dt_s)
    return DiscreteModel(
        Ad=E[:n, :n].copy(), Bd=E[:n, n : n + m].copy(), cd=E[:n, n + m].copy(), dt_s=float(dt_s)
    )


def discretize_with_delay(
    model: LtvModel, dt_s: float, delay_s: float, max_split: int = 8
) -> tuple[DiscreteModel, DiscreteModel]:
    """Exact zero-order holds over the period dt_s and over the dead time delay_s, s.

    Both are exponentials of the same augmented matrix (see `discretize`). When delay_s is a
    multiple m of dt_s / n for some n ≤ max_split (the timing profiles: delay = T/2), one
    exponential over h = dt_s / n gives both as powers, e^{M dt} = (e^{M h})^n and
    e^{M delay} = (e^{M h})^m, for the price of a few products instead of a second expm.
    """
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive finite period in s (got {dt_s})")
    if not (delay_s >= 0.0 and math.isfinite(delay_s)):
        raise ValueError(f"delay_s must be a non-negative finite time in s (got {delay_s})")
    n_x, n_u = model.B.shape
    aug = np.zeros((n_x + n_u + 1, n_x + n_u + 1))
    aug[:n_x, :n_x] = model.A
    aug[:n_x, n_x : n_x + n_u] = model.B
    aug[:n_x, n_x + n_u] = model.c
    split = next(
        (n for n in range(1, max_split + 1)
         if abs(delay_s * n / dt_s - round(delay_s * n / dt_s)) < 1e-9),
        None,
    )  # fmt: skip
    if split is None:
        E_T, E_d = expm(aug * dt_s), expm(aug * delay_s)
    else:
        E_h = expm(aug * (dt_s / split))
        powers = {1: E_h}
        E_T = _power(E_h, split, powers)
        m = round(delay_s * split / dt_s)
        E_d = _power(E_h, m, powers) if m else np.eye(aug.shape[0])

    def cut(E: np.ndarray, t: float) -> DiscreteModel:
        return DiscreteModel(
            Ad=E[:n_x, :n_x].copy(), Bd=E[:n_x, n_x : n_x + n_u].copy(),
            cd=E[:n_x, n_x + n_u].copy(), dt_s=float(t),
        )

    return cut(E_T, dt_s), cut(E_d, delay_s)


def _power(E: np.ndarray, k: int, memo: dict[int, np.ndarray]) -> np.ndarray:
    """E^k by repeated squaring, reusing the powers already in `memo`."""
    if k in memo:
        return memo[k]
    half = _power(E, k // 2, memo)
    out = half @ half if k % 2 == 0 else half @ half @ E
    memo[k] = out
    return out


# Pade coefficients b_k and the 1-norm bounds theta_m below which degree m is accurate to unit
# roundoff (Higham 2005, Table 2.3 / Eq. 2.10)
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (
        17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
        2162160.0, 110880.0, 3960.0, 90.0, 1.0,
    ),
    13: (
        64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0,
        1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0,
    ),
}  # fmt: skip
_THETA = ((3, 1.495585217958292e-2), (5, 2.539398330063230e-1), (7, 9.504178996162932e-1),
          (9, 2.097847961257068e0))  # fmt: skip
_THETA_13 = 5.371920351148152e0


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential e^M of a square matrix by scaling and squaring with Pade (Higham 2005)."""
    A = np.asarray(M, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {A.shape}")
    n = A.shape[0]
    norm = float(np.abs(A).sum(axis=0).max())
    if not math.isfinite(norm):  # any nan or inf entry makes the norm nan or inf
        raise ValueError("expm needs a finite matrix")
    ident = np.eye(n)
    A2 = A @ A
    for m, theta in _THETA:
        if norm <= theta:
            b = _PADE[m]
            powers = [ident, A2]
            while len(powers) <= m // 2:
                powers.append(powers[-1] @ A2)
            U = A @ sum(b[2 * k + 1] * powers[k] for k in range(m // 2 + 1))
            V = sum(b[2 * k] * powers[k] for k in range(m // 2 + 1))
            return np.linalg.solve(V - U, V + U)
    s = max(0, math.ceil(math.log2(norm / _THETA_13)))
    if s:
        A = A / 2.0**s
        A2 = A2 / 4.0**s
    b = _PADE[13]
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2
             + b[1] * ident)  # fmt: skip
    V = (A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2
         + b[0] * ident)  # fmt: skip
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E
