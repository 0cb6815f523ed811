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

NORMAL_BLOCK = 256  # samples' worth of standard normals a sensor draws from its generator at once


class _Normals:
    """The generator's standard normals `n` at a time (a sample's), drawn `NORMAL_BLOCK` samples
    at once: the same values in the same order as `rng.standard_normal(n)` per sample (numpy
    fills a block one normal after the other), without a generator call per sample."""

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self.rng = rng
        self.n = n
        self.buf = np.empty(n * NORMAL_BLOCK)
        self.k = self.buf.shape[0]  # nothing drawn yet: the first sample draws the first block

    def take(self) -> int:
        """Index in `buf` of the next `n` normals."""
        k = self.k
        if k == self.buf.shape[0]:
            self.rng.standard_normal(out=self.buf)
            k = 0
        self.k = k + self.n
        return k


@kernel
def strut_sample_into(now_m, forces_n, ring, head, leg, bias_n, consts, normal, k, out):
    """One leg's drive readings (Eqs. of docs/plant.md "Sensors") into `out` (3, 6):
    q = rint(L / res) * res (m, ties to even), v = (q_now - q_then) / window (m/s),
    f = (F + bias) + sigma n (N); q_then from `ring[head, leg]` (the true lengths `window`
    substeps ago), `consts` = (res m, window s, sigma N), n = `normal[k:k + 6]`.
    `StrutSensors.sample_reference` is the numpy form, bit for bit."""
    res_m, window_s, noise_n = consts[0], consts[1], consts[2]
    for i in range(now_m.shape[0]):
        q = np.rint(now_m[i] / res_m) * res_m
        out[0, i] = q
        out[1, i] = (q - np.rint(ring[head, leg, i] / res_m) * res_m) / window_s
        out[2, i] = (forces_n[i] + bias_n[leg, i]) + noise_n * normal[k + i]
    return 0


@kernel
def imu_sample_into(omega, force, bias_sigma, normal, k, out):
    """IMU readings into `out` (6,): gyro = (omega + b_g) + sigma_g n[:3] (rad/s), accel =
    (f + b_a) + sigma_a n[3:] (m/s^2); `bias_sigma` (2, 6) = biases, sigmas; n = `normal[k:k +
    6]`. `Imu.sample_reference` is the numpy form, bit for bit."""
    for i in range(3):
        out[i] = (omega[i] + bias_sigma[0, i]) + bias_sigma[1, i] * normal[k + i]
        out[3 + i] = (force[i] + bias_sigma[0, 3 + i]) + bias_sigma[1, 3 + i] * normal[k + 3 + i]
    return 0


@kernel
def imu_sample_world_into(rot, omega_w, accel_w, g, bias_sigma, normal, k, out):
    """`imu_sample_into` of the body-frame rate R^T omega and specific force R^T (a - g) (rad/s,
    m/s^2), `rot` = R the body's rotation, the rest in the world frame: each rotated component
    is (R[0, i] x0 + R[1, i] x1) + R[2, i] x2, the order of numpy's `R.T @ x`, so the result is
    `Imu.sample(R.T @ omega, R.T @ (a - g))` bit for bit (the tests hold it to that)."""
    for i in range(3):
        w = (rot[0, i] * omega_w[0] + rot[1, i] * omega_w[1]) + rot[2, i] * omega_w[2]
        f = ((rot[0, i] * (accel_w[0] - g[0]) + rot[1, i] * (accel_w[1] - g[1]))
             + rot[2, i] * (accel_w[2] - g[2]))
        out[i] = (w + bias_sigma[0, i]) + bias_sigma[1, i] * normal[k + i]
        out[3 + i] = (f + bias_sigma[0, 3 + i]) + bias_sigma[1, 3 + i] * normal[k + 3 + i]
    return 0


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
        self._consts = np.array([self.res, self.window_s, self.noise_n])
        self._normals = _Normals(rng, lengths0.shape[-1])
        self.compiled = compiled
        if compiled:
            n = lengths0.shape[-1]
            z = np.zeros(n)
            with registries_without_scipy():  # load (or compile) it now, not in the first tick
                strut_sample_into(z, z, self.ring, 0, 0, self.bias_n, self._consts,
                                  np.zeros(n * NORMAL_BLOCK), 0, np.empty((3, n)))

    def push(self, lengths_m: np.ndarray) -> None:
        """Record the true lengths at the end of a substep (the ring keeps `window` + 1)."""
        self.ring[self.head] = lengths_m
        self.head = (self.head + 1) % (self.window + 1)

    def sample(
        self, leg: int, lengths_m: np.ndarray, forces_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lengths m, velocities m/s, forces N), each (6,), for `leg` given its true lengths and
        forces now (rows of a fresh array; `strut_sample_into` compiled, `sample_reference` with
        `compiled` off).
        """
        if not self.compiled:
            return self.sample_reference(leg, lengths_m, forces_n)
        normals = self._normals
        k = normals.take()
        out = np.empty((3, lengths_m.shape[0]))
        # the slot about to be overwritten holds the length `window` substeps ago
        strut_sample_into(lengths_m, forces_n, self.ring, self.head, leg, self.bias_n,
                          self._consts, normals.buf, k, out)
        return out[0], out[1], out[2]

    def sample_reference(
        self, leg: int, lengths_m: np.ndarray, forces_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`sample` in numpy: the reference of `strut_sample_into`."""
        # both quantised in one pass (np.rint is what np.round does for 0 decimals); the slot
        # about to be overwritten holds the length `window` substeps ago
        both = self._now_old
        both[0] = lengths_m
        both[1] = self.ring[self.head, leg]
        q = np.rint(both / self.res) * self.res
        q_now = q[0]
        vel = (q_now - q[1]) / self.window_s
        normals = self._normals
        k = normals.take()
        f = forces_n + self.bias_n[leg] + self.noise_n * normals.buf[k:k + normals.n]
        return q_now, vel, f


class Imu:
    """Body IMU: gyro and accelerometer with bias and white noise (`compiled`: `imu_sample_into`,
    else `sample_reference`)."""

    def __init__(self, p: SensorParams, rng: np.random.Generator, compiled: bool = True) -> None:
        self.rng = rng
        self.period_ns = p.imu_period_ns
        bw = 0.5 * p.imu_rate_hz
        self.gyro_sigma = p.gyro_noise_density * np.sqrt(bw)
        self.accel_sigma = p.accel_noise_density * np.sqrt(bw)
        gyro_bias = rng.uniform(-p.gyro_bias_radps, p.gyro_bias_radps, size=3)
        accel_bias = rng.uniform(-p.accel_bias_mps2, p.accel_bias_mps2, size=3)
        # both sensors as one (6,) vector: rows biases, sigmas; the per-sensor biases are views
        self._bias_sigma = np.array([np.concatenate([gyro_bias, accel_bias]),
                                     np.repeat([self.gyro_sigma, self.accel_sigma], 3)])
        self._bias6, self._sigma6 = self._bias_sigma
        self.gyro_bias, self.accel_bias = self._bias6[:3], self._bias6[3:]
        self._normals = _Normals(rng, 6)
        self.compiled = compiled
        if compiled:
            z = np.zeros(3)
            with registries_without_scipy():  # load (or compile) it now, not in the first tick
                imu_sample_into(z, z, self._bias_sigma, np.zeros(6 * NORMAL_BLOCK), 0,
                                np.empty(6))
                imu_sample_world_into(np.eye(3), z, z, z, self._bias_sigma,
                                      np.zeros(6 * NORMAL_BLOCK), 0, np.empty(6))

    def sample(
        self, omega_body: np.ndarray, specific_force_body: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(gyro rad/s, accel m/s^2) in the body frame from the true rate and specific force (body
        frame); views of one fresh (6,) array.
        """
        if not self.compiled:
            return self.sample_reference(omega_body, specific_force_body)
        normals = self._normals
        k = normals.take()
        out = np.empty(6)
        imu_sample_into(omega_body, specific_force_body, self._bias_sigma, normals.buf, k, out)
        return out[:3], out[3:]

    def sample_world(
        self, rot: np.ndarray, omega_w: np.ndarray, accel_w: np.ndarray, g_w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """`sample(rot.T @ omega_w, rot.T @ (accel_w - g_w))` (the body's rotation, its angular
        rate rad/s, acceleration and gravity m/s^2 in the world frame) in one compiled call,
        bit for bit; with `compiled` off, that numpy form."""
        if not self.compiled:
            return self.sample_reference(rot.T @ omega_w, rot.T @ (accel_w - g_w))
        normals = self._normals
        k = normals.take()
        out = np.empty(6)
        imu_sample_world_into(rot, omega_w, accel_w, g_w, self._bias_sigma, normals.buf, k, out)
        return out[:3], out[3:]

    def sample_reference(
        self, omega_body: np.ndarray, specific_force_body: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """`sample` in numpy: the reference of `imu_sample_into`."""
        normals = self._normals
        k = normals.take()
        n = normals.buf[k:k + 6]
        out = np.concatenate((omega_body, specific_force_body))
        out += self._bias6
        out += self._sigma6 * n  # gyro: n[:3], accel: n[3:]
        return out[:3], out[3:]
