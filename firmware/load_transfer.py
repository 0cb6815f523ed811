"""Load transfer: the support-force targets of the force-tracking legs follow the body's specific
force (docs/controllers.md "Whole robot").

A force-tracking leg holds the support force it measured at enable. With the body level, the
support forces in the body frame must balance the specific force f = a - g the IMU measures
(m/s², body frame): accelerating forward (f_x > 0) loads the hind wheels, accelerating left
(f_y > 0) the right ones. No controller tracks a constant target through the drive ramp; the
targets get, per leg i (wheel contact at x_i, y_i from the CoM, m; up +z):

    Σ ΔF_i = 0,   Σ x_i ΔF_i = -M h f_x,   Σ y_i ΔF_i = -M h f_y

(the pitch and roll moment balance of the robot about its CoM, M h = Σ m_j h_j of the body and
the plates, h_j their heights above the ground), least-norm over the four wheels: ΔF = Aᵀ(AAᵀ)⁻¹b,
A = [1; x; y], b = (0, -M h f_x, -M h f_y). For wheels at (±L/2, ±W/2) this is
ΔF_i = -sx_i M h f_x / (2L) - sy_i M h f_y / (2W). f is the accelerometer low-passed (its noise
and the wheel hop stay out of the targets) minus its low-passed value at enable (its bias and the
stance's tilt are then no load transfer). A tilted body's gravity along its x, y enters f the
same way: the support split the tilt asks for.

An axis that pose-holding legs fix (firmware/attitude.py `AttitudeFeedback.pitch_free`,
`roll_free`: two holding legs on one side fix pitch, two at one end roll) gets no transfer: the
holding legs take it, and the tracking legs keep their targets as the paper's do. With the right
legs holding (`--legs left`), roll stays free: the body tips about the right wheel line, so the
left legs alone carry its moment, -M h f_y / W in all, which is the same per-leg term.

Geometry: wheels at (sx L/2, sy W/2) in the body's horizontal plane about the wheelbase centre;
heights from the body's CoM down: -mpc.body_base_z_m to the leg bases, geometry.neutral_height
to the plates, `wheel_below_plate_m` to the ground. Masses: mpc.body_mass_kg, plate.mass_kg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.config import Table

# leg order LF, LH, RF, RH (docs/conventions.md): +1 front / left
_SX = (1.0, -1.0, 1.0, -1.0)
_SY = (1.0, 1.0, -1.0, -1.0)


@dataclass(frozen=True)
class LoadTransferParams:
    """`[control.load_transfer]` in firmware/params.toml.

    enabled: add the load transfer to the force targets. lateral: include the f_y (roll) term.
    cutoff_hz: first-order low-pass of the
    accelerometer, Hz. wheelbase_m, track_m: wheel spacing, m. wheel_below_plate_m: ground below
    the plate joint plane at the neutral pose (wheel axle offset + radius), m.
    """

    enabled: bool = False
    lateral: bool = False
    cutoff_hz: float = 2.0
    wheelbase_m: float = 1.0
    track_m: float = 0.9
    wheel_below_plate_m: float = 0.277

    @classmethod
    def from_table(cls, t: Table) -> LoadTransferParams:
        p = cls(
            enabled=t.bool("enabled"),
            lateral=t.bool("lateral"),
            cutoff_hz=t.float("cutoff_hz", "Hz", positive=True, max=50.0),
            wheelbase_m=t.float("wheelbase_m", "m", positive=True, max=10.0),
            track_m=t.float("track_m", "m", positive=True, max=10.0),
            wheel_below_plate_m=t.float("wheel_below_plate_m", "m", nonneg=True, max=2.0),
        )
        t.done()
        return p


def transfer_matrix(x_m: np.ndarray, y_m: np.ndarray, mass_height_kgm: float) -> np.ndarray:
    """(n, 2) map from the specific force (f_x, f_y), m/s², to ΔF_i, N: the least-norm split of
    the module doc for wheels at x_m, y_m (m from the CoM) and M h = `mass_height_kgm` (kg m)."""
    a = np.vstack([np.ones_like(x_m), x_m, y_m])
    b = np.array([[0.0, 0.0], [-mass_height_kgm, 0.0], [0.0, -mass_height_kgm]])
    return a.T @ np.linalg.solve(a @ a.T, b)


class LoadTransfer:
    """ΔF_i (N) per leg: `update` with every valid IMU reading, `reset` at enable with the
    targets measured then; `target(i)` is leg i's support-force target now (N)."""

    def __init__(self, p: LoadTransferParams, body_mass_kg: float, body_base_z_m: float,
                 neutral_height_m: float, plate_mass_kg: float, n_legs: int = 4, *,
                 pitch_free: bool = True, roll_free: bool = True) -> None:
        self.p = p
        self.n_legs = n_legs
        plate_h = p.wheel_below_plate_m
        body_h = -body_base_z_m + neutral_height_m + plate_h
        mh = body_mass_kg * body_h + 4 * plate_mass_kg * plate_h
        x = np.array([s * p.wheelbase_m / 2 for s in _SX])
        y = np.array([s * p.track_m / 2 for s in _SY])
        axes = [float(pitch_free), float(roll_free and p.lateral)]
        self.matrix = transfer_matrix(x, y, mh)[:n_legs] * axes
        self.delta = np.zeros(n_legs)
        self.base = np.zeros(n_legs)
        self._f = np.zeros(2)
        self._f_ref = np.zeros(2)
        self._started = False
        self._active = False
        self._alpha_dt = -1.0
        self._alpha = 0.0

    def reset(self, targets_n: np.ndarray) -> None:
        """Enable: `targets_n` (N per leg, the support forces measured now) are the base targets,
        the low-passed specific force now is the reference (ΔF = 0)."""
        self.base[:] = targets_n
        self._f_ref[:] = self._f
        self.delta[:] = 0.0
        self._active = self.p.enabled

    def target(self, i: int) -> float:
        """Leg i's support-force target (N): its base target plus its load transfer."""
        return float(self.base[i] + self.delta[i])

    def update(self, accel_mps2: np.ndarray, dt_s: float) -> np.ndarray:
        """Low-pass the accelerometer's x, y (m/s², body frame) over `dt_s` (s); ΔF (N) per leg."""
        if not self._started:
            self._f[0], self._f[1] = float(accel_mps2[0]), float(accel_mps2[1])
            self._started = True
        else:
            if self._alpha_dt != dt_s:
                self._alpha = 1.0 - math.exp(-2.0 * math.pi * self.p.cutoff_hz * dt_s)
                self._alpha_dt = dt_s
            self._f[0] += self._alpha * (float(accel_mps2[0]) - self._f[0])
            self._f[1] += self._alpha * (float(accel_mps2[1]) - self._f[1])
        if self._active:
            dfx, dfy = self._f[0] - self._f_ref[0], self._f[1] - self._f_ref[1]
            m = self.matrix
            for i in range(self.n_legs):
                self.delta[i] = m[i, 0] * dfx + m[i, 1] * dfy
        return self.delta
