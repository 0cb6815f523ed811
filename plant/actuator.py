"""Electric-cylinder actuators: the 6 x n_legs drives as one vectorised bank.

Per strut (docs/plant.md has the sources):
- MODE_FORCE: the commanded force, saturated at +/-force_limit, passes a first-order lag of time
  constant tau (the drive's current loop; exact discretisation `F += (1 - exp(-dt/tau)) (F_cmd -
  F)`).
  The rod transmits `F_m - F_pre - F_fric`: the pretension F_pre (paper Table 1, 10 N) is an axial
  tension that is always present; friction (paper Table 1 coefficients) is a Stribeck curve whose
  normal load is the motor force magnitude:
  `F_c(v) = mu_d |F_m| + F_0 + (mu_s - mu_d) |F_m| exp(-(v/v_s)^2)` opposing the strut rate v,
  regularised as `F_c(v) v / sqrt(v^2 + v_eps^2)`; returned as a secant damper for the implicit
  solve.
- MODE_BRAKE: the holding brake locks the screw at the length the strut had when it braked: a stiff,
  damped position hold `-k_b (L - L_hold) - c_b L_dot` (plus the decaying motor force and
  pretension).
- End-stops at the stroke limits: `k_es` penetration spring plus a damper, in both modes.
- A drive whose last command is older than the command timeout brakes; at start every drive is
  braked.

Commands carry the time they take effect (`t_apply_ns`); they are queued and applied at the first
substep that starts at or after it, in arrival order for equal times.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from hal.jit import kernel
from plant.params import ActuatorParams, StrutParams

MODE_BRAKE = 0
MODE_FORCE = 1


def apply_commands_reference(
    mode: np.ndarray, hold_m: np.ndarray, target_n: np.ndarray, force_cmd_n: np.ndarray,
    last_cmd_ns: np.ndarray, lengths_m: np.ndarray, legs: np.ndarray, struts: np.ndarray,
    forces_n: np.ndarray, modes: np.ndarray, t_ns: int, limit_n: float,
) -> tuple[bool, int]:
    """Apply due commands k = 0.. in order at t_ns (in place); (any strut driven, the oldest
    driven strut's command time ns). The plain form of `apply_commands`."""
    for leg, strut, force, m in zip(legs.tolist(), struts.tolist(), forces_n.tolist(),
                                    modes.tolist(), strict=True):
        if m == MODE_BRAKE:
            if mode[leg, strut] != MODE_BRAKE:
                hold_m[leg, strut] = lengths_m[leg, strut]
            mode[leg, strut] = MODE_BRAKE
            target_n[leg, strut] = 0.0
        else:
            mode[leg, strut] = MODE_FORCE
            force_cmd_n[leg, strut] = target_n[leg, strut] = min(max(force, -limit_n), limit_n)
        last_cmd_ns[leg, strut] = t_ns
    driven = mode == MODE_FORCE
    if driven.any():
        return True, int(last_cmd_ns[driven].min())
    return False, 0


@kernel
def apply_commands(mode, hold_m, target_n, force_cmd_n, last_cmd_ns, lengths_m, legs, struts,
                   forces_n, modes, t_ns, limit_n):
    """`apply_commands_reference`, compiled (no fastmath: the same IEEE results)."""
    for k in range(legs.shape[0]):
        i, j = legs[k], struts[k]
        if modes[k] == MODE_BRAKE:
            if mode[i, j] != MODE_BRAKE:
                hold_m[i, j] = lengths_m[i, j]
            mode[i, j] = MODE_BRAKE
            target_n[i, j] = 0.0
        else:
            mode[i, j] = MODE_FORCE
            x = forces_n[k]
            if -limit_n > x:  # max(x, -limit), as Python's max picks (NaN stays NaN)
                x = -limit_n
            if limit_n < x:  # then min(x, limit)
                x = limit_n
            force_cmd_n[i, j] = x
            target_n[i, j] = x
        last_cmd_ns[i, j] = t_ns
    found = False
    oldest = np.int64(0)
    for i in range(mode.shape[0]):
        for j in range(mode.shape[1]):
            if mode[i, j] == MODE_FORCE and (not found or last_cmd_ns[i, j] < oldest):
                oldest = last_cmd_ns[i, j]
                found = True
    return found, oldest


@kernel
def lag_into(motor_force_n, target_n, alpha):
    """`motor += alpha * (target - motor)` element by element, in place (the current loop's
    exact first-order step); the same IEEE operations as the numpy expression."""
    m = motor_force_n.reshape(-1)
    t = target_n.reshape(-1)
    for k in range(m.shape[0]):
        m[k] += alpha * (t[k] - m[k])


class ActuatorBank:
    """Drive state for `n_legs` x 6 struts. Arrays are (n_legs, 6)."""

    def __init__(
        self, n_legs: int, act: ActuatorParams, strut: StrutParams, hold_m: np.ndarray
    ) -> None:
        self.p = act
        self.stroke = strut
        shape = (n_legs, 6)
        self.mode = np.full(shape, MODE_BRAKE, dtype=np.int8)
        self.hold_m = np.array(hold_m, dtype=float).reshape(shape)
        self.force_cmd_n = np.zeros(shape)
        self.motor_force_n = np.zeros(shape)
        self.last_cmd_ns = np.zeros(shape, dtype=np.int64)
        self._dmu = act.static_friction_coeff - act.dynamic_friction_coeff
        self._inv_vs2 = -1.0 / act.stribeck_velocity_mps**2
        self._eps2 = act.friction_reg_velocity_mps**2
        self.target_n = np.zeros(shape)  # what the current loop tracks: the command, 0 braked
        self._deadline_ns = 2**62  # no driven strut: nothing can time out
        self._alpha, self._alpha_dt = 1.0, -1.0
        self._queue: list[tuple[int, int, int, int, float, int]] = []
        self._seq = 0
        self.compiled = True  # apply commands with the compiled kernel (False: the reference)

    def command(self, leg: int, strut: int, force_n: float, mode: int, t_apply_ns: int) -> None:
        """Queue one drive command (validated by the caller)."""
        heapq.heappush(
            self._queue, (int(t_apply_ns), self._seq, leg, strut, float(force_n), int(mode))
        )
        self._seq += 1

    def update(self, t_ns: int, dt_s: float, lengths_m: np.ndarray) -> None:
        """At the start of the substep at t_ns: apply due commands, brake timed-out drives, advance
        the lag.
        """
        self.apply_due(t_ns, dt_s, lengths_m)
        if self.compiled:
            lag_into(self.motor_force_n, self.target_n, self._alpha)
        else:
            self.motor_force_n += self._alpha * (self.target_n - self.motor_force_n)

    @property
    def alpha(self) -> float:
        """The current loop's step factor `1 - exp(-dt/tau)` of the last `apply_due`'s dt."""
        return self._alpha

    def next_event_ns(self) -> int:
        """The earliest substep start at which `apply_due` has work (a queued command falls due
        or a driven strut can time out); before it, a substep only advances the lag."""
        head = self._queue[0][0] if self._queue else 2**62
        return min(head, self._deadline_ns + 1)

    def apply_due(self, t_ns: int, dt_s: float, lengths_m: np.ndarray) -> None:
        """`update` without the lag step: the events of the substep at t_ns (commands due,
        time-outs) and the lag factor of dt_s."""
        q = self._queue
        if q and q[0][0] <= t_ns:
            legs, struts, forces, modes = [], [], [], []
            pop = heapq.heappop
            while q and q[0][0] <= t_ns:
                _, _, leg, strut, force, mode = pop(q)
                legs.append(leg)
                struts.append(strut)
                forces.append(force)
                modes.append(mode)
            apply = apply_commands if self.compiled else apply_commands_reference
            driven, oldest = apply(
                self.mode, self.hold_m, self.target_n, self.force_cmd_n, self.last_cmd_ns,
                lengths_m, np.array(legs, np.int64), np.array(struts, np.int64),
                np.array(forces, np.float64), np.array(modes, np.int64), t_ns,
                float(self.p.force_limit_n),
            )
            self._deadline_ns = int(oldest) + self.p.silence_timeout_ns if driven else 2**62
        # The timeout test runs only once the oldest driven strut's command can have expired.
        if t_ns > self._deadline_ns:
            stale = (self.mode == MODE_FORCE) & (
                t_ns - self.last_cmd_ns > self.p.silence_timeout_ns
            )
            self.hold_m[stale] = lengths_m[stale]
            self.mode[stale] = MODE_BRAKE
            self.target_n[stale] = 0.0
            self._update_deadline()
        if dt_s != self._alpha_dt:
            tau = self.p.current_loop_tau_s
            self._alpha = 1.0 if tau == 0.0 else -math.expm1(-dt_s / tau)
            self._alpha_dt = dt_s

    def _update_deadline(self) -> None:
        driven = self.mode == MODE_FORCE
        if driven.any():
            self._deadline_ns = int(self.last_cmd_ns[driven].min()) + self.p.silence_timeout_ns
        else:
            self._deadline_ns = 2**62

    def axial(self, lengths_m: np.ndarray, rates_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axial strut force split for the integrator: `f = f_explicit - c * L_dot` (N, N s/m).

        f > 0 pushes. Braked struts: brake spring explicit, brake damper in c; driven struts: motor
        force less pretension explicit, friction as its secant damper in c; end-stops add to both.
        """
        p = self.p
        fm = self.motor_force_n
        braked = self.mode == MODE_BRAKE
        f = fm - p.pretension_n
        if braked.all():
            f -= p.brake_stiffness * (lengths_m - self.hold_m)
            c = np.full(f.shape, p.brake_damping)
        else:
            v2 = rates_mps * rates_mps
            mag = np.abs(fm)
            # Stribeck: mu_d |F| + F_0, rising to mu_s |F| + F_0 at standstill (Table 1)
            f_c = mag * (p.dynamic_friction_coeff + self._dmu * np.exp(v2 * self._inv_vs2))
            c = (f_c + p.friction_floor_n) / np.sqrt(v2 + self._eps2)
            if braked.any():
                f -= np.where(braked, p.brake_stiffness * (lengths_m - self.hold_m), 0.0)
                c = np.where(braked, p.brake_damping, c)
        st = self.stroke
        if lengths_m.min() < st.min_length_m or lengths_m.max() > st.max_length_m:
            lo = np.maximum(st.min_length_m - lengths_m, 0.0)
            hi = np.maximum(lengths_m - st.max_length_m, 0.0)
            f = f + st.endstop_stiffness * (lo - hi)
            c = c + np.where((lo > 0.0) | (hi > 0.0), st.endstop_damping, 0.0)
        return f, c
