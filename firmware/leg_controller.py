"""One leg's controller: outer force loop → reference → inner pose loop → six strut forces (Fig. 1).

Per cycle, in this order (all in the leg base frame A, SI):

1. reference: the leg's mission reference pose at t (and its preview over the MPC horizon);
2. outer loop (`outer` = "adaptive" | "constant" | "off"): the support-force error along A's Z
   becomes a Z offset of the reference (Eqs. 14-19 or 20-27, firmware/impedance.py);
3. G/s module: integral action on the pose tracking error, added to the MPC's reference
   (firmware/gs.py);
4. inner loop: the MPC (Eq. 13) on the prediction model of Eqs. (11)-(12), re-linearised at the
   estimated state with the measured external wrench as a known disturbance; or the PI baseline.
5. the X/Y plate force `LegInputs.f_xy` (the IMU yaw damping, firmware/attitude.py) is added to
   the MPC's command (only those two wrench components change; not on the PI path).

Anti-windup across the loops: a leg whose last command had a strut beyond `[control]
windup_fraction` of the hardware's force limit (`[drives]`) is `saturated`; while it or another
leg is (`LegInputs.others_saturated`, the caller's), its outer impedance loop and G/s module hold
their integrals: the offsets stop growing while the struts cannot deliver more force, instead
of loading the saturated (e.g. pose-holding) legs further until they yield.

The body-level loop's inputs (`LegInputs`: the attitude correction of the force target and the
yaw-damping plate force) are arguments of `step`, filled by the caller in a structure it
allocated at boot; the controller keeps a copy of the last ones (`last_inputs`, telemetry).

When no leg holds pose (`--legs all`), a force-tracking leg has the MPC's X and Y plate force
scaled by `xy_gain` (fixed at construction, from `[control] free_tilt_xy_gain`): the MPC models
the plate on an inertial base, but with every leg soft in Z a lateral plate force also tilts the
light body about its CoM (roll 14.4 kg m², ~1 m above the plates: ~3.6 kg per leg against the
6.4 kg plate), so the lateral loop's gain was ~2.8 times its design and, with the dead time, it
limit-cycled at ~38 Hz (roll; ~40 Hz in pitch with X; docs/controllers.md).

Force-tracking legs on the robot (`[control] z_force_mode`, docs/controllers.md "Whole robot"):
hybrid force/position. The MPC keeps x, y and the attitude (its Z weights are 0 for that leg)
and the Z force of its command is replaced by the force law of `_z_force`: the support-force
target (plus `LegInputs.f_correction`) and a soft spring to the impedance's Z
reference. A stiff Z pose loop against the 2e5 N/m tyre cannot track force to a few percent
with ~5 ms of dead time and lag (measured: 40-60 % RMS).

Actuation path (what the inner loop predicts over): the sensors are sampled at SYNC (t_k); the
command computed from them reaches the drives `delay_s` later (sensor window + compute, from the
timing profile, plus `control.command_transport_s` for the frames on the bus) and is held there
for a period; each drive's current loop follows its command with a first-order lag
(`control.actuator_lag_s`). With `control.lag_model` (default) the prediction model carries the
six actual strut forces as states (firmware/model.py `with_actuator_lag`; the load cells give
their value at t_k), and the MPC's initial state is the estimate propagated over the dead time
with the previous command, exactly (zero-order hold, `discretize_with_delay`). The MPC's
outputs y_1..y_Np then refer to t_k + delay + i·T, and the reference preview is sampled at those
instants (with twist references from its differences when the MPC weights the twist). Without
`lag_model` the lag is treated as extra dead time (kept for comparison, docs/controllers.md).

Numerics: on the MPC path one cycle is two compiled calls around piqp (firmware/kernels/
control.py): G/s, the reference preview, the model with both holds and the initial state, and the
condensing in `mpc_pre_into`; the Z force law, the X/Y scale, the yaw push and the saturation flag
in `wrench_edits_into`; all on buffers allocated at construction, and bit for bit the single
kernels with numpy between them (the path kept after `_step_compiled` in `step`, which the kernel
tests compare). `compiled=False` runs the numpy reference instead (`_linearise_ref`,
`_preview_ref`, general `expm`), which the tests compare to a tolerance.

Time base: the reference is sampled at the SYNC instant t_k the estimate belongs to, not at the
compute-phase time the task runs at (t_k + sensor window): reading it 1 ms late made both
controllers look 1 ms faster than they are (measured: a constant -0.97 ms "delay").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from firmware.dynamics import GRAVITY_A
from firmware.errors import KinematicsError
from firmware.estimator import LegEstimate
from firmware.geometry import LegGeometry, PlateParams
from firmware.gs import GsModule, GsParams
from firmware.impedance import (
    AdaptiveImpedance,
    AdaptiveImpedanceParams,
    ConstantImpedance,
    ConstantImpedanceParams,
)
from firmware.kernels import control as kc
from firmware.kernels import model as km
from firmware.kernels.linalg import solve_into
from firmware.kinematics import jacobian
from firmware.load_transfer import LoadTransferParams
from firmware.model import (
    BaseBody,
    DiscreteModel,
    continuous_model,
    discretize_with_delay,
    with_actuator_lag,
)
from firmware.mpc import Mpc, MpcParams
from firmware.pi import PiController, PiParams
from firmware.references import Reference
from firmware.rotation import euler_rate_matrix, rotation_matrix
from hal.config import Table

CONTROLLERS = ("mpc", "pi")
HARDWARE = ("rig", "robot")
"""What the firmware can drive: the paper's single-leg rig, the whole robot (`[drives.<name>]`)."""


def _zero_z(w: tuple[float, ...]) -> tuple[float, ...]:
    return (w[0], w[1], 0.0, *w[3:])


def _f64(a: np.ndarray) -> np.ndarray:
    """`a` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


OUTER_LOOPS = ("adaptive", "constant", "off")


def drive_force_limit(t: Table, hardware: str) -> float:
    """`[drives]`: every hardware's strut force limit (N, symmetric), parsed; `hardware`'s one.

    The one owner of the limit the controllers respect: the MPC's input box (Eq. 13, `MpcParams`
    u_min_n/u_max_n), the PI's clamp and the whole-robot saturation rule derive from it.
    """
    if hardware not in HARDWARE:
        raise t.error(hardware, f"is not a known hardware (known: {', '.join(HARDWARE)})")
    limits = {}
    for name in HARDWARE:
        sub = t.table(name)
        limits[name] = sub.float("force_limit_n", "N", positive=True)
        sub.done()
    t.done()
    return limits[hardware]


@dataclass(frozen=True)
class ControlParams:
    """`[control]`: what the inner loop knows about the actuation path.

    actuator_lag_s: the drives' current-loop time constant, s. lag_model: carry the strut forces
    as states (else the lag counts as dead time). pretension_n: the rods' constant tension the
    load cells see on top of the motor force (paper Table 1), N. command_transport_s: mean time
    of the command frames on the bus after the compute phase, s. use_external_wrench: feed the
    estimated external wrench into the prediction (the rig has none; the robot's wheels do).
    z_force_mode: a force-tracking leg (outer loop on) commands its Z force directly instead of
    letting the MPC hold the Z reference (docs/controllers.md "Whole robot"); then
    z_stiffness_n_per_m (N/m) and z_damping_n_s_per_m (N s/m) are the soft spring and damper
    that tie the plate to the outer loop's Z reference and velocity. free_tilt_xy_gain (-): the
    scale of a force-tracking leg's MPC X, Y plate force when no leg holds pose (set by the
    caller as `LegController.xy_gain`; see the module doc). windup_fraction (-): a strut command
    beyond this fraction of the force limit holds the outer loops' integrals (module doc).
    load_transfer: `[control.load_transfer]`, the force targets' load transfer
    (firmware/load_transfer.py).
    """

    actuator_lag_s: float = 0.0015
    lag_model: bool = True
    pretension_n: float = 10.0
    command_transport_s: float = 0.0
    use_external_wrench: bool = True
    z_force_mode: bool = True
    z_stiffness_n_per_m: float = 6000.0
    z_damping_n_s_per_m: float = 0.0
    free_tilt_xy_gain: float = 1.0
    windup_fraction: float = 0.98
    load_transfer: LoadTransferParams = field(default_factory=LoadTransferParams)

    @classmethod
    def from_table(cls, t: Table) -> ControlParams:
        p = cls(
            actuator_lag_s=t.float("actuator_lag_s", "s", nonneg=True, max=0.05),
            lag_model=t.bool("lag_model"),
            pretension_n=t.float("pretension_n", "N", nonneg=True, max=200.0),
            command_transport_s=t.float("command_transport_s", "s", nonneg=True, max=0.01),
            use_external_wrench=t.bool("use_external_wrench"),
            z_force_mode=t.bool("z_force_mode"),
            z_stiffness_n_per_m=t.float("z_stiffness_n_per_m", "N/m", positive=True, max=1.0e6),
            z_damping_n_s_per_m=t.float("z_damping_n_s_per_m", "N s/m", nonneg=True, max=1.0e4),
            free_tilt_xy_gain=t.float("free_tilt_xy_gain", "", positive=True, max=1.0),
            windup_fraction=t.float("windup_fraction", "-", positive=True, max=1.0),
            load_transfer=LoadTransferParams.from_table(t.table("load_transfer")),
        )
        if p.lag_model and p.actuator_lag_s == 0.0:
            raise t.error("lag_model", "needs actuator_lag_s > 0 (or set lag_model = false)")
        t.done()
        return p


@dataclass(frozen=True)
class ControllerParams:
    """Every controller parameter set of firmware/params.toml, as parsed by their owners."""

    control: ControlParams
    mpc: MpcParams
    gs: GsParams
    constant: ConstantImpedanceParams
    adaptive: AdaptiveImpedanceParams
    pi: PiParams


@dataclass
class LegInputs:
    """The body-level loop's inputs to one leg's controller for one cycle (firmware/attitude.py).

    Allocated once by the caller and filled in place before each `LegController.step`.
    f_correction: N, added to the support-force target (attitude feedback).
    f_xy: (2,) N, X and Y force on the plate in A added to the MPC's command (yaw damping).
    others_saturated: another leg's struts are at their force limit: this leg's outer loops hold
    (anti-windup across the loops, so they do not drive the saturated legs into yielding).
    """

    f_correction: float = 0.0
    f_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    others_saturated: bool = False

    def clear(self) -> None:
        """No input: zero correction and plate force, no saturation elsewhere."""
        self.f_correction = 0.0
        self.f_xy[:] = 0.0
        self.others_saturated = False

    def copy_from(self, other: LegInputs) -> None:
        """Take `other`'s values (no allocation)."""
        self.f_correction = float(other.f_correction)
        self.f_xy[:] = other.f_xy
        self.others_saturated = bool(other.others_saturated)


_NO_INPUTS = LegInputs()


class _Linearisation:
    """Eq. (11) at the estimate, its exact holds over T and over the dead time, and the MPC's
    initial state propagated over the dead time, on the compiled kernels (firmware/kernels/
    model.py; buffers allocated here once). Reference: `LegController._linearise_ref`."""

    def __init__(self, geom: LegGeometry, plate: PlateParams, nx: int, period_s: float,
                 delay_s: float, cp: ControlParams, body: BaseBody) -> None:
        self._base = np.array(geom.base_cols)
        self._plate_cols = np.array(geom.plate_cols)
        self._inertia = np.array(plate.inertia)
        self._inertia_inv = np.array(plate.inertia_inv)
        self._use_wrench = cp.use_external_wrench
        self._lag = cp.lag_model
        k = 1.0 / cp.actuator_lag_s if cp.lag_model else 0.0
        f0 = cp.pretension_n if cp.lag_model else 0.0
        self._consts = np.array([plate.mass_kg, *GRAVITY_A, k, f0, period_s, delay_s,
                                 *body.consts()])
        self._zero6 = np.zeros(6)
        self.J = np.zeros((6, 6))
        # after pose, twist, wrench, strut forces and u_prev: the buffers of leg_model_into
        self._head = (self._base, self._plate_cols, self._inertia, self._inertia_inv,
                      self._consts)
        self._ws = np.zeros(km.LEG_WS)
        self.model = DiscreteModel(np.zeros((nx, nx)), np.zeros((nx, 6)), np.zeros(nx),
                                   period_s)
        self.x0 = np.zeros(nx)
        self._du = np.zeros(6)
        self._lu = np.zeros((6, 6))
        self._piv = np.zeros(6, dtype=np.int64)
        m = self.model
        self._tail = (self.J, m.Ad, m.Bd, m.cd, self.x0, self._ws)
        self.w = np.zeros(6)  # the wrench edits' scratch (kernels/control.py)
        self.edit_ws = (self.w, self._du, self._lu, self._piv)

    def wrench(self, est: LegEstimate) -> np.ndarray:
        """The external wrench the prediction uses (zeros unless `use_external_wrench`)."""
        return est.wrench_ext if self._use_wrench else self._zero6

    def update(self, est: LegEstimate, u_prev: np.ndarray):
        """(model over T, x0 at t_k + delay, J_p at the estimated pose) for this cycle."""
        wrench = est.wrench_ext if self._use_wrench else self._zero6
        pose = np.ascontiguousarray(est.pose, dtype=np.float64)
        m = self.model
        if not km.leg_model_into(
                self._base, self._plate_cols, self._inertia, self._inertia_inv, self._consts,
                pose, np.ascontiguousarray(est.twist, dtype=np.float64),
                np.ascontiguousarray(wrench, dtype=np.float64),
                np.ascontiguousarray(est.strut_forces, dtype=np.float64),
                np.ascontiguousarray(u_prev, dtype=np.float64), self.J, m.Ad, m.Bd, m.cd,
                self.x0, self._ws):
            raise KinematicsError(
                f"Euler rates undefined at pitch = {pose[4]:.6g} rad (gimbal lock)")
        return m, self.x0, self.J

    def solve_jacobian(self, J: np.ndarray, w: np.ndarray) -> np.ndarray:
        """J_p⁻¹ w (6,), into a reused buffer; raises if J_p is singular."""
        if not solve_into(J, w, self._du, self._lu, self._piv):
            raise np.linalg.LinAlgError("strut Jacobian is singular")
        return self._du


class LegController:
    """Outer impedance loop + inner MPC (or PI) for one leg; `step` does no I/O."""

    def __init__(
        self,
        geom: LegGeometry,
        plate: PlateParams,
        params: ControllerParams,
        *,
        kind: str,
        outer: str,
        reference: Reference,
        period_s: float,
        delay_s: float,
        xy_gain: float = 1.0,
        free_base: bool = False,
        compiled: bool = True,
    ) -> None:
        if kind not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS} (got {kind!r})")
        if outer not in OUTER_LOOPS:
            raise ValueError(f"outer loop must be one of {OUTER_LOOPS} (got {outer!r})")
        self.kind = kind
        self.outer = outer
        self._geom = geom
        self._plate = plate
        self._reference = reference
        self._dt = period_s
        self._dt_ns = round(period_s * 1e9)
        cp = params.control
        self._cp = cp
        dead = delay_s + cp.command_transport_s
        # the lag as extra dead time only when the model does not carry it
        self._delay = dead if cp.lag_model else dead + cp.actuator_lag_s
        self._preview_shift_ns = round(self._delay * 1e9) + self._dt_ns
        self._np = params.mpc.np
        self._nx = 18 if cp.lag_model else 12
        # hybrid force/position: a force-tracking leg leaves Z to the force law below, so the
        # MPC must not fight it (zero Z weight; its other five axes are unchanged)
        self.force_z = outer != "off" and kind == "mpc" and cp.z_force_mode
        mp = params.mpc
        if self.force_z:
            mp = replace(mp, q_diag=_zero_z(mp.q_diag), qv_diag=_zero_z(mp.qv_diag))
        self.mpc = Mpc(mp, nx=self._nx, compiled=compiled)
        self._compiled = compiled
        self._u_lim = (params.mpc.u_min_n, params.mpc.u_max_n)
        self._sat_lim = (cp.windup_fraction * params.mpc.u_min_n,
                         cp.windup_fraction * params.mpc.u_max_n)
        self.saturated = False  # the last command had a strut at its force limit
        self._mg = -plate.mass_kg * GRAVITY_A[2]
        self.gs = GsModule(params.gs)
        self.pi = PiController(params.pi, geom, plate, *self._u_lim)
        self.impedance = (
            AdaptiveImpedance(params.adaptive, period_s)
            if outer == "adaptive"
            else ConstantImpedance(params.constant)
            if outer == "constant"
            else None
        )
        self._u_prev = np.zeros(6)
        self._x0 = np.zeros(self._nx)
        self._y_ref = np.zeros((self._np, self.mpc.ny))
        # scale of the MPC's X, Y plate force (force_z legs only; the caller's, fixed at boot)
        self._xy_gain = np.full(2, float(xy_gain))
        self._scale_xy = self.force_z and float(xy_gain) != 1.0
        # the body's share of the plate's motion in A (the robot's base moves; the rig's does not)
        self._body = BaseBody(mp.body_mass_kg, mp.body_inertia_kgm2, mp.body_base_z_m,
                              mp.body_share if free_base else 0.0)
        self._lin = _Linearisation(geom, plate, self._nx, period_s, self._delay, cp, self._body)
        self._w = np.zeros(6)
        self._out = np.zeros(6)
        self.f_target = 0.0
        self.z_offset = 0.0
        self.last_inputs = LegInputs()  # what the last step was given (telemetry)
        self.last_result = None
        self.last_ref = reference.sample(0).copy()
        # the compiled MPC path (`_step_compiled`): its buffers and constants, set once
        self._fused = compiled and kind == "mpc"
        if self._fused:
            self.mpc.use_period(period_s)
        # a constant reference (`Reference.constant`) is sampled here once, not every cycle
        self._const_ref = bool(getattr(reference, "constant", False))
        n_ext = self._np if self.mpc.ny == 6 else self._np + 2
        self._ref_sample = _f64(reference.sample(0)).copy()
        self._ref_ext = _f64(reference.preview(0, self._dt_ns, n_ext)).copy()
        self._pre = np.zeros(kc.PRE_OUT)
        self._ref_now = np.zeros(6)
        self._fz = np.zeros(kc.EDIT_CONSTS)
        self._fz[2] = self._delay
        self._fz[5] = cp.z_stiffness_n_per_m
        self._fz[6] = cp.z_damping_n_s_per_m
        self._fz[7] = self._mg
        self._fz[9], self._fz[10] = self._sat_lim
        if self._fused:  # the compiled calls' fixed arguments, bound once (a step is every cycle)
            lin = self._lin
            self._pre_gs = self.gs.kernel_args(period_s)  # the same arrays at a fixed period
            self._pre_mid = (period_s, self._ref_now, self._y_ref, *lin._head)
            self._pre_tail = (*lin._tail, self.mpc.ny, *self.mpc.condense_args, self._pre)
            self._edit_head = (lin.J, self.force_z, self._scale_xy, self._xy_gain)
            self._edit_tail = (self._fz, *self._u_lim, *lin.edit_ws)
            self._zero_wrench = lin._zero6
            self._use_wrench = cp.use_external_wrench
        self._seen: tuple = (None,) * 4  # the estimate's vectors known to be float64 C arrays

    def fill_msg(self, msg: dict, command: np.ndarray, est: LegEstimate) -> None:
        """The "/fw/leg<i>/control" message (firmware/topics.py): `command` is what the app
        sent this cycle (N), `est` the estimate the step used."""
        res = self.last_result
        inp = self.last_inputs
        msg["controller"] = self.kind
        msg["outer"] = self.outer
        msg["ref"] = self.last_ref.tolist()
        msg["command"] = command.tolist()
        if res is not None:
            msg["mpc_status"] = res.status
            msg["mpc_iterations"] = res.iterations
            msg["mpc_solve_time_s"] = res.solve_time_s
            msg["mpc_cost"] = res.cost
            msg["mpc_slack"] = res.slack
            msg["fallback"] = bool(res.fallback)
        else:
            msg["mpc_status"] = "none"
            msg["mpc_iterations"] = 0
            msg["mpc_solve_time_s"] = 0.0
            msg["mpc_cost"] = 0.0
            msg["mpc_slack"] = 0.0
            msg["fallback"] = False
        msg["z_offset"] = self.z_offset
        msg["f_target"] = self.f_target
        msg["f_correction"] = inp.f_correction
        msg["f_xy"] = inp.f_xy.tolist()
        msg["f_meas"] = est.support_force
        st = self.impedance.state if self.impedance is not None else None
        msg["imp_e"] = float(st.e) if st is not None else 0.0
        msg["imp_e_dot"] = float(st.e_dot) if st is not None else 0.0
        msg["imp_w"] = float(getattr(st, "w", 0.0)) if st is not None else 0.0

    def activate(self, est: LegEstimate, f_target: float) -> None:
        """Bumpless start: previous command = measured strut forces, loops reset."""
        self._u_prev = np.array(est.strut_forces, dtype=np.float64)  # a float64 C copy
        self.f_target = f_target
        self.last_inputs.clear()
        self.z_offset = 0.0
        self.gs.reset()
        self.pi.reset()
        self.saturated = False
        if self.impedance is not None:
            self.impedance.reset()

    def step(self, est: LegEstimate, t_ns: int, t_sample_ns: int | None = None,
             inputs: LegInputs | None = None) -> np.ndarray:
        """Six strut force commands (N), computed at `t_ns` from sensors sampled at `t_sample_ns`.

        t_sample_ns: the cycle's SYNC instant t_k (the estimate's time, which the dead time
        `delay_s` counts from). None: the start of the period containing t_ns, which is t_k when
        the ticks sit on multiples of the period (the lockstep harness); the executive's
        `tick_start_ns(tick)` is the general answer. inputs: the body-level loop's inputs this
        cycle (None: none).
        """
        inp = _NO_INPUTS if inputs is None else inputs
        self.last_inputs.copy_from(inp)
        t_k = t_ns - t_ns % self._dt_ns if t_sample_ns is None else int(t_sample_ns)
        f_goal = self.f_target + inp.f_correction
        hold = self.saturated or inp.others_saturated  # anti-windup across the loops
        if self.impedance is not None:
            self.z_offset = self.impedance.step(est.support_force, f_goal, self._dt, hold=hold)
        if self._fused:
            return self._step_compiled(est, t_k, f_goal, hold, inp)
        ref_now = self._reference.sample(t_k).copy()
        ref_now[2] += self.z_offset
        self.last_ref = ref_now
        if self.kind == "pi":
            if self.pi.p.accel_feedforward:
                u = self.pi.step(ref_now, est, self._dt, *self._ref_motion(t_k))
            else:
                u = self.pi.step(ref_now, est, self._dt)
            self._u_prev = u
            self.saturated = self._at_limit(u)
            return u
        correction = self.gs.step(ref_now - est.pose, self._dt, freeze=hold)
        preview = self._preview(t_k, correction)
        if self._compiled:
            model_d, x0, J = self._lin.update(est, self._u_prev)
        else:
            model_d, x0, J = self._linearise_ref(est)
        res = self.mpc.solve(model_d, x0, preview, self._u_prev)
        self.last_result = res
        u = res.u
        f_xy = inp.f_xy
        push = bool(f_xy[0] != 0.0 or f_xy[1] != 0.0)
        if self.force_z or push:
            # the wrench edits below act on w = J_p u (Eq. 10) at the estimated pose
            if J is None:
                pose = est.pose
                J = jacobian(self._geom, pose, rotation_matrix(pose[3], pose[4], pose[5]))
            if self.force_z:
                u = self._z_force(est, ref_now[2], u, J, f_goal)
            if self._scale_xy:
                u = self._scale_xy_force(J, u)
            if push:
                u = self._add_xy_force(J, u, f_xy)
        self._u_prev = u
        self.saturated = self._at_limit(u)
        return u

    def _step_compiled(self, est: LegEstimate, t_k: int, f_goal: float, hold: bool,
                       inp: LegInputs) -> np.ndarray:
        """The MPC path of `step` in two compiled calls around piqp (firmware/kernels/
        control.py): the same steps and numbers as the reference path below it in `step`."""
        mpc = self.mpc
        ny = mpc.ny
        if self._const_ref:
            sample, ext = self._ref_sample, self._ref_ext
        else:
            ref = self._reference
            n, dt_ns = self._np, self._dt_ns
            t1 = t_k + self._preview_shift_ns
            ext = _f64(ref.preview(t1, dt_ns, n) if ny == 6
                       else ref.preview(t1 - dt_ns, dt_ns, n + 2))
            sample = _f64(ref.sample(t_k))
        u_prev = self._u_prev  # float64 C: set by `activate` and below only
        pose, twist, forces = est.pose, est.twist, est.strut_forces
        wrench = est.wrench_ext if self._use_wrench else self._zero_wrench
        seen = self._seen
        if not (pose is seen[0] and twist is seen[1] and wrench is seen[2]
                and forces is seen[3]):
            pose, twist, wrench, forces = self._as_f64(pose, twist, wrench, forces)
        pre = self._pre
        ref_now = self._ref_now
        kc.mpc_pre_into(sample, self.z_offset, hold, *self._pre_gs, ext, *self._pre_mid, pose,
                        twist, wrench, forces, u_prev, *self._pre_tail)
        self.last_ref = ref_now
        if pre[0] == 0.0:
            raise KinematicsError(
                f"Euler rates undefined at pitch = {pose[4]:.6g} rad (gimbal lock)")
        res = mpc.solve_condensed(u_prev, pre)
        self.last_result = res
        u = res.u.copy()
        fz = self._fz
        if self.force_z:
            fz[0] = pose[2]
            fz[1] = twist[2]
            fz[3] = self.impedance.state.e_dot
            fz[4] = f_goal
            fz[8] = ref_now[2]
        sat = kc.wrench_edits_into(u, *self._edit_head, _f64(inp.f_xy), *self._edit_tail)
        if sat < 0:
            raise np.linalg.LinAlgError("strut Jacobian is singular")
        self._u_prev = u
        self.saturated = sat == 1
        return u

    def _as_f64(self, *vectors: np.ndarray) -> tuple[np.ndarray, ...]:
        """The estimate's vectors as float64 C arrays, remembered: the next cycle's vectors are
        these very arrays only where no copy was made (an array's dtype and layout never
        change), so only then is the conversion skipped."""
        self._seen = out = tuple(_f64(v) for v in vectors)
        return out

    def _ref_motion(self, t_k: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference twist (6,) and acceleration (6,) where the command lands (t_k + delay), by
        central differences over one period; angular ones as T(ε) ε̇, T(ε) ε̈ (the Ṫ ε̇ term,
        second order in the rates, is left out)."""
        dt = self._dt
        ext = self._reference.preview(t_k + self._preview_shift_ns - 2 * self._dt_ns,
                                      self._dt_ns, 3)
        rate = (ext[2] - ext[0]) * (0.5 / dt)
        acc = (ext[2] - 2.0 * ext[1] + ext[0]) * (1.0 / (dt * dt))
        e = ext[1]
        t_e = euler_rate_matrix(e[3], e[4], e[5])
        twist = np.concatenate([rate[:3], t_e @ rate[3:]])
        accel = np.concatenate([acc[:3], t_e @ acc[3:]])
        return twist, accel

    def _at_limit(self, u: np.ndarray) -> bool:
        """Whether a strut command is beyond `windup_fraction` of the force limit."""
        lo, hi = self._sat_lim
        return bool(u.max() >= hi or u.min() <= lo)

    def _linearise_ref(self, est: LegEstimate):
        """The numpy reference of `_Linearisation.update`: Eq. (11) with the drives' lag, the
        exact holds over the period and the dead time (general expm), x0 over the dead time."""
        cp = self._cp
        model_c = continuous_model(
            self._geom, self._plate, est.pose, est.twist,
            wrench_ext=est.wrench_ext if cp.use_external_wrench else None,
            body=self._body, strut_forces=est.strut_forces,
        )
        x0 = self._x0
        x0[:6] = est.pose
        x0[6:12] = est.twist
        if cp.lag_model:
            model_c = with_actuator_lag(model_c, cp.actuator_lag_s, cp.pretension_n)
            x0[12:] = est.strut_forces
        model_d, dead = discretize_with_delay(model_c, self._dt, self._delay)
        return model_d, dead.Ad @ x0 + dead.Bd @ self._u_prev + dead.cd, None

    def _z_force(self, est: LegEstimate, z_ref: float, u: np.ndarray, J: np.ndarray,
                 f_goal: float) -> np.ndarray:
        """Replace the Z force of the MPC's command by the force law of a force-tracking leg.

        Desired support force (N), with the plate's Z and Z rate predicted to when the command
        lands (t_k + delay):  F_d = F_r + k_z (z - z_ref) + b_z (ż - ė),  ė = the outer loop's
        Z velocity, F_r = f_goal (the target plus the caller's correction); in static balance
        (Eq. 10) the struts' Z force on the plate is then (J_p u)_z = m_p g - F_d. Only the Z
        force changes: u += δ J_p⁻¹ e_z.
        """
        cp = self._cp
        pose = est.pose
        z_dot = float(est.twist[2])
        z = float(pose[2]) + z_dot * self._delay
        v_ref = self.impedance.state.e_dot if self.impedance is not None else 0.0
        f_d = (f_goal + cp.z_stiffness_n_per_m * (z - z_ref)
               + cp.z_damping_n_s_per_m * (z_dot - v_ref))
        delta = (self._mg - f_d) - float(J[2] @ u)
        w = self._w
        w[:] = 0.0
        w[2] = delta
        return self._apply_wrench(J, u, w)

    def _scale_xy_force(self, J: np.ndarray, u: np.ndarray) -> np.ndarray:
        """u with the plate's X and Y force (Eq. 10, w = J_p u) scaled by `xy_gain`, the other
        four wrench components unchanged: u += J_p⁻¹ ((g - 1) ∘ w_xy)."""
        w = self._w
        w[:] = 0.0
        w[0] = (self._xy_gain[0] - 1.0) * (J[0] @ u)  # 1-D dots: summed first to last
        w[1] = (self._xy_gain[1] - 1.0) * (J[1] @ u)
        return self._apply_wrench(J, u, w)

    def _add_xy_force(self, J: np.ndarray, u: np.ndarray, f_xy: np.ndarray) -> np.ndarray:
        """u + J_p⁻¹ (F_x e_x + F_y e_y): only the plate's X and Y force change (Eq. 10)."""
        w = self._w
        w[:] = 0.0
        w[:2] = f_xy
        return self._apply_wrench(J, u, w)

    def _apply_wrench(self, J: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """clip(u + J_p⁻¹ w) into the input box (a fresh array: the caller may keep it)."""
        du = self._lin.solve_jacobian(J, w) if self._compiled else np.linalg.solve(J, w)
        lo, hi = self._u_lim
        return np.minimum(np.maximum(u + du, lo), hi)

    def _preview(self, t_k: int, correction: np.ndarray) -> np.ndarray:
        """References of y_1..y_Np at t_k + delay + i·T: poses (np, 6), plus twists (np, 12)
        when the MPC weights them (central differences of the pose preview, ω = T(ε) ε̇)."""
        n, dt_ns = self._np, self._dt_ns
        t1 = t_k + self._preview_shift_ns
        if self.mpc.ny == 6:
            pv = self._reference.preview(t1, dt_ns, n)
            pv[:, 2] += self.z_offset
            pv += correction
            return pv
        ext = self._reference.preview(t1 - dt_ns, dt_ns, n + 2)
        if self._compiled:
            km.twist_preview_into(np.ascontiguousarray(ext, dtype=np.float64), self._dt,
                                  self.z_offset, np.ascontiguousarray(correction, np.float64),
                                  self._y_ref)
            return self._y_ref
        return self._preview_ref(ext, correction)

    def _preview_ref(self, ext: np.ndarray, correction: np.ndarray) -> np.ndarray:
        """Numpy reference of `kernels.model.twist_preview_into`."""
        n = self._np
        out = self._y_ref
        out[:, :6] = ext[1:-1]
        out[:, 2] += self.z_offset
        out[:, :6] += correction
        rates = (ext[2:] - ext[:-2]) * (0.5 / self._dt)
        out[:, 6:9] = rates[:, :3]
        for i in range(n):
            e = ext[i + 1]
            out[i, 9:] = euler_rate_matrix(e[3], e[4], e[5]) @ rates[i, 3:]
        return out
