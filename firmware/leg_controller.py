"""One leg's controller: outer force loop → reference → inner pose loop → six strut forces (Fig. 1).

Per cycle, in this order (all in the leg base frame A, SI):

1. reference: the leg's mission reference pose at t (and its preview over the MPC horizon);
2. outer loop (`outer` = "adaptive" | "constant" | "off"): the support-force error along A's Z
   becomes a Z offset of the reference (Eqs. 14-19 or 20-27, firmware/impedance.py);
3. G/s module: integral action on the pose tracking error, added to the MPC's reference
   (firmware/gs.py);
4. inner loop: the MPC (Eq. 13) on the prediction model of Eqs. (11)-(12), re-linearised at the
   estimated state with the measured external wrench as a known disturbance; or the PI baseline.

Actuation delay: a command computed at t_k reaches the drives `delay_s` later (sensor window,
compute, bus), and the drives' current loop follows it with a first-order lag
(`control.actuator_lag_s`). The MPC's initial state is the estimate predicted over delay + lag
with the previous command (one explicit Euler step of Eq. 11; a first-order lag acts like a dead
time of its time constant at the loop's frequencies), the usual dead-time compensation, and the
reference preview is sampled at the instants the predicted outputs y_1..y_Np refer to
(t_k + delay + i·T). Without this the loop is unstable at the 3 ms hardware period (measured).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware.estimator import LegEstimate
from firmware.geometry import LegGeometry, PlateParams
from firmware.gs import GsModule, GsParams
from firmware.impedance import (
    AdaptiveImpedance,
    AdaptiveImpedanceParams,
    ConstantImpedance,
    ConstantImpedanceParams,
)
from firmware.model import continuous_model, discretize
from firmware.mpc import Mpc, MpcParams
from firmware.pi import PiController, PiParams
from firmware.references import Reference
from hal.config import Table

CONTROLLERS = ("mpc", "pi")
OUTER_LOOPS = ("adaptive", "constant", "off")


@dataclass(frozen=True)
class ControlParams:
    """`[control]`: what the inner loop knows about the actuation path."""

    actuator_lag_s: float  # nominal current-loop time constant of the drives

    @classmethod
    def from_table(cls, t: Table) -> ControlParams:
        p = cls(actuator_lag_s=t.float("actuator_lag_s", "s", nonneg=True, max=0.05))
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
        self._delay = delay_s + params.control.actuator_lag_s
        self._preview_shift_ns = round(delay_s * 1e9) + self._dt_ns
        self._np = params.mpc.np
        self.mpc = Mpc(params.mpc)
        self.gs = GsModule(params.gs)
        self.pi = PiController(params.pi, geom, plate)
        self.impedance = (
            AdaptiveImpedance(params.adaptive)
            if outer == "adaptive"
            else ConstantImpedance(params.constant)
            if outer == "constant"
            else None
        )
        self._u_prev = np.zeros(6)
        self._x0 = np.zeros(12)
        self.f_target = 0.0
        self.z_offset = 0.0
        self.last_result = None
        self.last_ref = reference.sample(0).copy()

    def activate(self, est: LegEstimate, f_target: float) -> None:
        """Bumpless start: previous command = measured strut forces, loops reset."""
        self._u_prev = est.strut_forces.copy()
        self.f_target = f_target
        self.z_offset = 0.0
        self.gs.reset()
        self.pi.reset()
        if self.impedance is not None:
            self.impedance.reset()

    def step(self, est: LegEstimate, t_ns: int) -> np.ndarray:
        """Six strut force commands (N) for the cycle starting at `t_ns`."""
        if self.impedance is not None:
            self.z_offset = self.impedance.step(est.support_force, self.f_target, self._dt)
        ref_now = self._reference.sample(t_ns).copy()
        ref_now[2] += self.z_offset
        self.last_ref = ref_now
        if self.kind == "pi":
            u = self.pi.step(ref_now, est, self._dt)
            self._u_prev = u
            return u
        correction = self.gs.step(ref_now - est.pose, self._dt)
        preview = self._reference.preview(t_ns + self._preview_shift_ns, self._dt_ns, self._np)
        preview[:, 2] += self.z_offset
        preview += correction
        model_c = continuous_model(
            self._geom, self._plate, est.pose, est.twist, wrench_ext=est.wrench_ext
        )
        x0 = self._x0
        x0[:6] = est.pose
        x0[6:] = est.twist
        x0 += self._delay * (model_c.A @ x0 + model_c.B @ self._u_prev + model_c.c)
        model_d = discretize(model_c, self._dt)
        res = self.mpc.solve(model_d, x0, preview, self._u_prev)
        self.last_result = res
        self._u_prev = res.u
        return res.u
