"""Honest sensors: what the drives' encoders and load cells and the body IMU report.

Each noisy sensor draws from its own numpy Generator (spawned from the run seed by the caller), so
adding a reading somewhere does not shift another sensor's noise. Values and sources: docs/plant.md.

- Strut encoder: length quantised to the resolution (round to the nearest count); velocity as a
  drive
  computes it, the difference of two quantised positions `velocity_window` apart divided by that
  window (rounded to whole substeps, at least one).
- Strut load cell: the axial force the rod transmits, plus a per-cell constant bias drawn uniformly
  in +/-bias at start, plus white Gaussian noise of sigma per sample.
- IMU (at the body CoM, axes = body frame R): gyro = body angular rate, accelerometer = specific
  force
  `R_b^T (a - g)`; each axis has a constant bias (uniform in +/-bias) and white noise of sigma
  `density * sqrt(rate / 2)` (noise density over the Nyquist bandwidth).
"""

from __future__ import annotations

import numpy as np

from hal.jit import kernel, registries_without_scipy
from plant.params import SensorParams


@kernel
def strut_sample(now_m, then_m, res_m, window_s, forces_n, bias_n, noise_n, normal):
    """One leg's drive readings (Eqs. of docs/plant.md "Sensors"), fresh arrays (6,):
    q = rint(L / res) * res (m, ties to even), v = (q_now - q_then) / window (m/s),
    f = (F + bias) + sigma n (N), with `normal` the generator's six standard normals.
    `StrutSensors.sample_reference` is the numpy form, bit for bit."""
    n = now_m.shape[0]
    q = np.empty(n)
    v = np.empty(n)
    f = np.empty(n)
    for i in range(n):
        q[i] = np.rint(now_m[i] / res_m) * res_m
        v[i] = (q[i] - np.rint(then_m[i] / res_m) * res_m) / window_s
        f[i] = (forces_n[i] + bias_n[i]) + noise_n * normal[i]
    return q, v, f


class StrutSensors:
    """Encoders and load cells of n_legs x 6 struts; `push` records each substep's true lengths."""

    def __init__(
        self, p: SensorParams, substep_ns: int, rng: np.random.Generator, lengths0: np.ndarray,
        compiled: bool = True,
    ) -> None:
        self.res = p.encoder_resolution_m
        self.window = max(1, round(p.velocity_window_s * 1e9 / substep_ns))
        self.window_s = self.window * substep_ns * 1e-9
        self.noise_n = p.load_cell_noise_n
        self.rng = rng
        self.bias_n = rng.uniform(-p.load_cell_bias_n, p.load_cell_bias_n, size=lengths0.shape)
        # the true lengths of the last `window` + 1 substeps; row `head` is the next one written
        self.ring = np.repeat(lengths0[None].astype(float), self.window + 1, axis=0)
        self.head = 0
        self._now_old = np.empty((2, lengths0.shape[-1]))  # a leg's lengths now and `window` ago
        self.compiled = compiled
        if compiled:
            z = np.zeros(lengths0.shape[-1])
            with registries_without_scipy():  # load (or compile) it now, not in the first tick
                strut_sample(z, z, 1.0, 1.0, z, z, 0.0, z)

    def push(self, lengths_m: np.ndarray) -> None:
        """Record the true lengths at the end of a substep (the ring keeps `window` + 1)."""
        self.ring[self.head] = lengths_m
        self.head = (self.head + 1) % (self.window + 1)

    def sample(
        self, leg: int, lengths_m: np.ndarray, forces_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lengths m, velocities m/s, forces N), each (6,), for `leg` given its true lengths and
        forces now (fresh arrays; `strut_sample` compiled, `sample_reference` with `compiled`
        off).
        """
        if not self.compiled:
            return self.sample_reference(leg, lengths_m, forces_n)
        # the slot about to be overwritten holds the length `window` substeps ago
        return strut_sample(lengths_m, self.ring[self.head, leg], self.res, self.window_s,
                            forces_n, self.bias_n[leg], self.noise_n, self.rng.standard_normal(6))

    def sample_reference(
        self, leg: int, lengths_m: np.ndarray, forces_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`sample` in numpy: the reference of `strut_sample`."""
        # both quantised in one pass (np.rint is what np.round does for 0 decimals); the slot
        # about to be overwritten holds the length `window` substeps ago
        both = self._now_old
        both[0] = lengths_m
        both[1] = self.ring[self.head, leg]
        q = np.rint(both / self.res) * self.res
        q_now = q[0]
        vel = (q_now - q[1]) / self.window_s
        f = forces_n + self.bias_n[leg] + self.noise_n * self.rng.standard_normal(6)
        return q_now, vel, f


class Imu:
    """Body IMU: gyro and accelerometer with bias and white noise."""

    def __init__(self, p: SensorParams, rng: np.random.Generator) -> None:
        self.rng = rng
        self.period_ns = p.imu_period_ns
        bw = 0.5 * p.imu_rate_hz
        self.gyro_sigma = p.gyro_noise_density * np.sqrt(bw)
        self.accel_sigma = p.accel_noise_density * np.sqrt(bw)
        gyro_bias = rng.uniform(-p.gyro_bias_radps, p.gyro_bias_radps, size=3)
        accel_bias = rng.uniform(-p.accel_bias_mps2, p.accel_bias_mps2, size=3)
        # both sensors as one (6,) vector: the same element-wise arithmetic in fewer calls; the
        # per-sensor biases are views of it
        self._bias6 = np.concatenate([gyro_bias, accel_bias])
        self.gyro_bias, self.accel_bias = self._bias6[:3], self._bias6[3:]
        self._sigma6 = np.repeat([self.gyro_sigma, self.accel_sigma], 3)

    def sample(
        self, omega_body: np.ndarray, specific_force_body: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(gyro rad/s, accel m/s^2) in the body frame from the true rate and specific force (body
        frame).
        """
        n = self.rng.standard_normal(6)
        out = np.concatenate((omega_body, specific_force_body))
        out += self._bias6
        out += self._sigma6 * n  # gyro: n[:3], accel: n[3:]
        return out[:3], out[3:]
