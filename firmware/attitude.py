"""Body roll and pitch from the IMU: a complementary filter.

The gyro is integrated through the Euler-rate map (inverse of paper Eq. 1's T) for the fast part;
the accelerometer's specific-force direction gives roll and pitch for the slow part (valid when
the body's own acceleration is small against g), blended with time constant `tau_s`:

    phi   <- a (phi + phi_dot dt) + (1 - a) atan2(a_y, a_z)
    theta <- a (theta + theta_dot dt) + (1 - a) atan2(-a_x, sqrt(a_y² + a_z²)),   a = tau/(tau+dt)

Yaw is not observable from the accelerometer and is not estimated (the controller does not need it).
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

    @classmethod
    def from_table(cls, t: Table) -> AttitudeParams:
        p = cls(tau_s=t.float("tau_s", "s", positive=True))
        t.done()
        return p


class AttitudeFilter:
    """Roll and pitch (rad) of the body frame R in the world from gyro (rad/s) and accel (m/s²)."""

    def __init__(self, p: AttitudeParams) -> None:
        self._tau = p.tau_s
        self.roll = 0.0
        self.pitch = 0.0
        self._started = False

    def reset(self) -> None:
        self._started = False
        self.roll = self.pitch = 0.0

    def update(self, gyro: np.ndarray, accel: np.ndarray, dt_s: float) -> tuple[float, float]:
        ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
        roll_acc = math.atan2(ay, az)
        pitch_acc = math.atan2(-ax, math.hypot(ay, az))
        if not self._started:
            self.roll, self.pitch = roll_acc, pitch_acc
            self._started = True
            return self.roll, self.pitch
        p, q, r = float(gyro[0]), float(gyro[1]), float(gyro[2])
        sr, cr = math.sin(self.roll), math.cos(self.roll)
        cp = math.cos(self.pitch)
        tp = math.tan(self.pitch)
        roll_dot = p + (q * sr + r * cr) * tp
        pitch_dot = q * cr - r * sr
        if abs(cp) < 1e-6:  # gimbal lock: hold the accelerometer's answer
            roll_dot = pitch_dot = 0.0
        a = self._tau / (self._tau + dt_s)
        self.roll = a * (self.roll + roll_dot * dt_s) + (1.0 - a) * roll_acc
        self.pitch = a * (self.pitch + pitch_dot * dt_s) + (1.0 - a) * pitch_acc
        return self.roll, self.pitch
