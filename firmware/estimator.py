"""Per-leg state estimation from the strut sensors (DESIGN.md, cycle step 4).

From the six encoder lengths the platform pose is found by warm-started Newton-Raphson forward
kinematics; the platform twist follows from the drive-reported strut velocities through the
Jacobian (L_dot = J_p^T nu, paper Eq. 10); the strut forces measured by the load cells give the
wrench the struts put on the plate (J_p f), and the Newton-Euler balance of Eq. (10) gives the
external wrench at the wheel:

    w_ext = M_p a + C_p nu - J_p f - w_g,     a = (nu_k - nu_{k-1}) / T

The inertial term matters: without it, every acceleration the controller commands would come
back as a "disturbance" of -M_p a, which the MPC (which predicts with w_ext) would then cancel.

Its Z force component is the leg's support force along A's Z, N, positive when the ground pushes
up. The external wrench is low-pass filtered (first order, `estimator.wrench_cutoff_hz`) because
load-cell noise would otherwise go straight into the MPC's disturbance term.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware.dynamics import coriolis_matrix, gravity_wrench, mass_matrix
from firmware.errors import KinematicsError
from firmware.geometry import LegGeometry, PlateParams
from firmware.kernels import estimator as ke
from firmware.kernels import kinematics as kk
from firmware.kinematics import FkStatus, forward_kinematics, jacobian
from firmware.rotation import rotation_matrix
from hal.config import Table


@dataclass(frozen=True)
class EstimatorParams:
    """Estimator tuning (`[estimator]` in firmware/params.toml)."""

    wrench_cutoff_hz: float
    fk_max_iter: int

    @classmethod
    def from_table(cls, t: Table) -> EstimatorParams:
        p = cls(
            wrench_cutoff_hz=t.float("wrench_cutoff_hz", "Hz", positive=True),
            fk_max_iter=t.int("fk_max_iter", min=1, max=100),
        )
        t.done()
        return p


@dataclass
class LegEstimate:
    """What the controller knows about one leg after the estimate step (SI, frame A)."""

    pose: np.ndarray = field(default_factory=lambda: np.zeros(6))
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    lengths: np.ndarray = field(default_factory=lambda: np.zeros(6))
    strut_forces: np.ndarray = field(default_factory=lambda: np.zeros(6))
    wrench_ext: np.ndarray = field(default_factory=lambda: np.zeros(6))
    support_force: float = 0.0
    fk_iterations: int = 0
    fk_status: str = "none"
    valid: bool = False


_estimate_into = ke.estimate_into
_estimate_legs_into = ke.estimate_legs_into
_CONVERGED = kk.FK_CONVERGED
_FK_STATUS = {kk.FK_CONVERGED: "converged", kk.FK_NOT_CONVERGED: "not_converged",
              kk.FK_SINGULAR: "singular"}
FK_TOL_M = 1e-10
"""Forward kinematics converges at max |L_i(q) - L_i| <= this, m (firmware/kinematics.py)."""
FK_COND_MAX = 1e8
"""Forward kinematics reports SINGULAR above this condition number of dL/dq (-)."""


def _floats(x) -> list[float]:
    """Python floats of a vector (`tolist` for a float64 array: the same floats, one call)."""
    return x.tolist() if type(x) is np.ndarray and x.dtype == np.float64 else list(map(float, x))


class LegEstimator:
    """Pose, twist and external wrench of one leg from its encoder and load-cell readings.

    compiled: the step runs on firmware/kernels (FK, Jacobian, the wrench balance) on buffers
    allocated here; False: the numpy reference `_update_ref`, which the kernel tests hold it to.
    """

    def __init__(self, geom: LegGeometry, plate: PlateParams, p: EstimatorParams, *,
                 compiled: bool = True) -> None:
        self._geom = geom
        self._plate = plate
        self._p = p
        self._compiled = compiled
        self._base = np.array(geom.base_cols)
        self._plate_cols = np.array(geom.plate_cols)
        self._inertia = np.array(plate.inertia)
        self._twist_k = np.zeros(6)
        self._wrench_k = np.zeros(6)
        self._piv = np.zeros(6, dtype=np.int64)
        self._alpha_dt = -1.0
        self._alpha = 0.0
        self._pose_k = np.zeros(6)
        self._ws = np.zeros(ke.EST_WS)
        self._flags = np.zeros(2, dtype=np.int64)  # have a previous twist, filter started
        self._consts = np.array([FK_TOL_M, float(p.fk_max_iter), FK_COND_MAX, plate.mass_kg,
                                 0.0, 0.0])
        self._twist_prev: np.ndarray | None = None
        self._w_struts_prev = np.zeros(6)
        self._w_g = gravity_wrench(plate)
        self._guess = geom.neutral_pose().copy()
        self._wrench_f: np.ndarray | None = None
        self.est = LegEstimate(pose=self._guess.copy())
        self._banked = False
        self._bind()

    def _bind(self) -> None:
        """estimate_into's arguments before and after the readings, bound once (and at reset,
        which replaces the warm start)."""
        self._head = (self._base, self._plate_cols, self._inertia, self._consts)
        self._tail = (self._guess, self._pose_k, self._twist_k, self._wrench_k, self._w_g,
                      self._flags, self._ws, self._piv)

    def fill_msg(self, msg: dict) -> None:
        """The "/fw/leg<i>/estimate" message of the current estimate (firmware/topics.py)."""
        e = self.est
        msg["pose"] = e.pose.tolist()
        msg["twist"] = e.twist.tolist()
        msg["strut_lengths"] = _floats(e.lengths)
        msg["strut_forces"] = _floats(e.strut_forces)
        msg["wrench_ext"] = e.wrench_ext.tolist()
        msg["support_force"] = e.support_force
        msg["fk_iterations"] = e.fk_iterations
        msg["fk_status"] = e.fk_status
        msg["valid"] = e.valid

    def reset(self, guess: np.ndarray | None = None) -> None:
        """Forget the filter state; warm-start FK from `guess` (default: the neutral pose)."""
        g = np.array(self._geom.neutral_pose() if guess is None else guess, dtype=float)
        if self._banked:
            self._guess[:] = g  # a row of the bank's stacked buffer (`EstimatorBank`)
        else:
            self._guess = g
        self._wrench_f = None
        self._twist_prev = None
        self._flags[:] = 0
        self.est = LegEstimate(pose=self._guess.copy())
        self._bind()

    def update(
        self,
        lengths: np.ndarray,
        velocities: np.ndarray,
        forces: np.ndarray,
        sensors_valid: bool,
        dt_s: float,
    ) -> LegEstimate:
        """One estimate step; `est.valid` is False unless every sensor and FK succeeded."""
        if not self._compiled:
            return self._update_ref(lengths, velocities, forces, sensors_valid, dt_s)
        est = self.est
        est.lengths = lengths
        est.strut_forces = forces
        if not sensors_valid:
            est.valid = False
            est.fk_status = "sensors_invalid"
            return est
        target = np.ascontiguousarray(lengths, dtype=np.float64)
        if target.shape != (6,):
            raise ValueError(f"lengths must have shape (6,), got {target.shape}")
        if dt_s != self._alpha_dt:
            self._set_dt(dt_s)
        if est.twist is not self._twist_k:
            self._adopt(est)
        status, iters = _estimate_into(
            *self._head, target, np.ascontiguousarray(velocities, dtype=np.float64),
            np.ascontiguousarray(forces, dtype=np.float64), *self._tail)
        return self._finish(est, target, status, iters)

    def _adopt(self, est: LegEstimate) -> None:
        """The estimate's vectors become this object's buffers (their values kept)."""
        self._pose_k[:] = est.pose
        self._twist_k[:] = est.twist
        self._wrench_k[:] = est.wrench_ext
        est.pose, est.twist, est.wrench_ext = self._pose_k, self._twist_k, self._wrench_k

    def _set_dt(self, dt_s: float) -> None:
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * self._p.wrench_cutoff_hz * dt_s)
        self._alpha_dt = dt_s
        self._consts[4] = dt_s
        self._consts[5] = self._alpha

    def _finish(self, est: LegEstimate, target: np.ndarray, status: int,
                iters: int) -> LegEstimate:
        """The kernel's (FK status, iterations) into the estimate, or the error they mean."""
        if status != _CONVERGED:
            if status == kk.FK_BAD_LENGTHS:
                raise KinematicsError(
                    f"strut lengths must be finite and positive (got {target.tolist()})")
            if iters < 0:
                raise np.linalg.LinAlgError("strut Jacobian is singular; twist undefined")
            est.fk_iterations = iters
            est.fk_status = _FK_STATUS[status]
            est.valid = False
            return est
        if iters < 0:
            raise np.linalg.LinAlgError("strut Jacobian is singular; twist undefined")
        est.fk_iterations = iters
        est.fk_status = "converged"
        est.support_force = float(self._wrench_k[2])
        est.valid = True
        return est

    def _take(self, lengths: np.ndarray, forces: np.ndarray, sensors_valid: bool) -> LegEstimate:
        """The cycle's readings into the estimate; invalid sensors make it invalid (no FK)."""
        est = self.est
        est.lengths = lengths
        est.strut_forces = forces
        if not sensors_valid:
            est.valid = False
            est.fk_status = "sensors_invalid"
        return est

    def _update_ref(
        self,
        lengths: np.ndarray,
        velocities: np.ndarray,
        forces: np.ndarray,
        sensors_valid: bool,
        dt_s: float,
    ) -> LegEstimate:
        """The numpy reference of `update` (same results to rounding)."""
        est = self._take(lengths, forces, sensors_valid)
        if not sensors_valid:
            return est
        fk = forward_kinematics(self._geom, lengths, self._guess, max_iter=self._p.fk_max_iter)
        est.fk_iterations = fk.iterations
        est.fk_status = fk.status.name.lower()
        if fk.status is not FkStatus.CONVERGED:
            est.valid = False
            return est
        pose = fk.pose
        self._guess = pose
        R = rotation_matrix(pose[3], pose[4], pose[5])
        J = jacobian(self._geom, pose, R)
        twist = np.linalg.solve(J.T, velocities)
        est.pose = pose
        est.twist = twist
        w_struts = J @ forces
        if self._twist_prev is not None:
            # the finite-difference acceleration is the mean over the last period: balance it
            # against the struts' mean wrench over the same period, not the latest sample
            accel = (twist - self._twist_prev) / dt_s
            w_ext = mass_matrix(self._plate, R) @ accel
            w_ext += coriolis_matrix(self._plate, R, twist[3:]) @ twist
            w_ext -= 0.5 * (w_struts + self._w_struts_prev)
            w_ext -= self._w_g
        else:
            w_ext = -w_struts - self._w_g
        self._twist_prev = twist
        self._w_struts_prev = w_struts
        if self._wrench_f is None:
            self._wrench_f = w_ext
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * self._p.wrench_cutoff_hz * dt_s)
            self._wrench_f = self._wrench_f + alpha * (w_ext - self._wrench_f)
        est.wrench_ext = self._wrench_f
        est.support_force = float(self._wrench_f[2])
        est.valid = True
        return est


class EstimatorBank:
    """Every leg's compiled `LegEstimator.update` in one kernel call (`estimate_legs_into`).

    The estimators' buffers become rows of stacked arrays allocated here (their values kept), so
    each `LegEstimator` still steps alone on its row and a bank step is bit for bit the legs'
    own steps. `readings`: (n, 3, 6) float64, leg i's strut lengths m, velocities m/s and forces
    N in rows 0, 1, 2, which the caller's drivers fill in place each cycle (hal/rx.py
    `LegBusRx(readings=...)`).
    """

    def __init__(self, estimators: Sequence[LegEstimator], readings: np.ndarray) -> None:
        n = len(estimators)
        if not all(e._compiled for e in estimators):
            raise ValueError("an estimator bank steps compiled estimators only")
        if (readings.shape != (n, 3, 6) or readings.dtype != np.float64
                or not readings.flags.c_contiguous):
            raise ValueError(f"readings must be C-contiguous float64 ({n}, 3, 6), got "
                             f"{readings.dtype} {readings.shape}")
        self.legs = tuple(estimators)
        self.readings = readings
        self._lengths = tuple(readings[i, 0] for i in range(n))
        self._forces = tuple(readings[i, 2] for i in range(n))
        self._status = np.zeros((n, 2), dtype=np.int64)

        def stack(name: str, dtype=np.float64) -> np.ndarray:
            rows = [getattr(e, name) for e in estimators]
            out = np.zeros((n, *rows[0].shape), dtype=dtype)
            for i, e in enumerate(estimators):
                out[i] = rows[i]
                setattr(e, name, out[i])
            return out

        arrays = [stack(a) for a in ("_base", "_plate_cols", "_inertia", "_consts")]
        tail = [stack("_guess"), stack("_pose_k"), stack("_twist_k"), stack("_wrench_k"),
                stack("_w_g"), stack("_flags", np.int64), stack("_ws"),
                stack("_piv", np.int64)]
        for e in estimators:
            e._banked = True
            e._bind()
            e._adopt(e.est)  # the estimates' vectors are the rows from now on
        self._head = (*arrays, readings)
        self._tail = (*tail, self._status)
        self._dt = -1.0

    def update(self, ok: np.ndarray, dt_s: float) -> None:
        """One estimate step of every leg: `LegEstimator.update(lengths, velocities, forces,
        ok[i], dt_s)` of each, on the readings; ok: (n,) bool, every sensor of leg i valid."""
        legs = self.legs
        if dt_s != self._dt:
            for e in legs:
                e._set_dt(dt_s)
            self._dt = dt_s
        for e in legs:
            if e.est.twist is not e._twist_k:  # a reset's new estimate
                e._adopt(e.est)
        _estimate_legs_into(*self._head, ok, *self._tail)  # stops at an error (raised below)
        status = self._status.tolist()
        for i, e in enumerate(legs):
            est = e.est
            est.lengths = self._lengths[i]
            est.strut_forces = self._forces[i]
            if not ok[i]:
                est.valid = False
                est.fk_status = "sensors_invalid"
                continue
            st, it = status[i]
            e._finish(est, self._lengths[i], st, it)
