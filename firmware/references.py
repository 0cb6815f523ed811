"""Reference generators for the leg's pose, in the leg base frame A (m, rad).

Every reference is a pure function of integer time (ns): `sample(t_ns)` gives the pose (6,)
`(x, y, z, roll, pitch, yaw)` and `preview(t_ns, dt_ns, n)` the (n, 6) poses at
`t_ns + k·dt_ns` for k = 0 … n-1 (the MPC asks for `preview(t + T, T, Np)`: y_r,1 … y_r,Np of
Eq. 13). All offsets are around a `base_pose`, normally the neutral pose (0, 0, -0.976, 0, 0, 0).
Time is converted to float seconds only relative to the reference's own start (t - t0), so the
result does not drift with the absolute time.

- `Hold`: constant pose.
- `Step`: `amplitude` on one axis from `t0_ns` (the paper's 0.15 m X step, Sec. 4).
- `ShapedStep`: the same step through the time-optimal profile under |accel| ≤ a_max and
  |vel| ≤ v_max (trapezoidal velocity, or triangular when v_max is not reached). A 0.15 m step
  cannot be followed instantly with ±700 N struts; this is the fastest reference a
  force-limited leg can follow, and the honest yardstick for the rise time.
- `Sine`: amplitude·sin(2π f (t - t0) + phase) on one axis (the paper's pitch sines).
- `BezierSwing`: the swing-leg curve of Sec. 5.1 / Fig. 7: A → C along +X in 3 s, chord
  |AC| = 320 mm, arch 80 mm = furthest distance of the curve from the chord, along +Z (up).
  Deviation: the paper calls 320 mm the "arch height" and 80 mm the "arch width" yet defines
  them as |AC| and the distance of B from AC; we use those definitions. The curve is the cubic
  Bezier P0 = A, P1 = A + h ẑ, P2 = C + h ẑ, P3 = C with h = arch / 0.75 (a cubic with raised
  inner control points peaks at 3/4 of their height, at s = ½), timed by the quintic
  s(τ) = 10τ³ - 15τ⁴ + 6τ⁵, so velocity and acceleration are zero at A and at C.
- `PreMove`: a combinator: from `start_pose` to where another reference is at `t1_ns`, along the
  same quintic over [t0_ns, t1_ns], then that reference (e.g. neutral → A before a swing, so the
  leg is never asked to jump 0.16 m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
NEUTRAL_POSE = (0.0, 0.0, -0.976, 0.0, 0.0, 0.0)
"""The neutral pose of docs/conventions.md (m, rad)."""


class Reference(Protocol):
    """A pose reference in frame A, a pure function of integer time.

    Optional: `constant = True` declares the pose independent of time (then a caller may sample
    it once and reuse the arrays; `Hold`)."""

    def sample(self, t_ns: int) -> np.ndarray:
        """Pose (6,) at `t_ns`, m and rad."""
        ...

    def preview(self, t_ns: int, dt_ns: int, n: int) -> np.ndarray:
        """(n, 6) poses at t_ns + k·dt_ns, k = 0 … n-1."""
        ...


def axis_index(axis: str | int) -> int:
    """Index 0..5 of an axis given by name (`AXES`) or index."""
    if isinstance(axis, str):
        if axis not in AXES:
            raise ValueError(f"axis must be one of {', '.join(AXES)} (got {axis!r})")
        return AXES.index(axis)
    if not 0 <= int(axis) < 6:
        raise ValueError(f"axis index must be 0..5 (got {axis})")
    return int(axis)


def _base(base_pose: Sequence[float]) -> np.ndarray:
    b = np.array(base_pose, dtype=float)
    if b.shape != (6,) or not np.all(np.isfinite(b)):
        raise ValueError(f"base_pose must be 6 finite numbers (got {base_pose!r})")
    b.flags.writeable = False
    return b


def _rel_s(t_ns: int, dt_ns: int, n: int, t0_ns: int) -> np.ndarray:
    """(t_ns + k·dt_ns - t0_ns) · 1e-9 for k = 0 … n-1, s: the same int → float rounding as
    `sample`'s `(t - t0) * 1e-9`, as long as the times fit in int64."""
    return (int(t_ns) - t0_ns + int(dt_ns) * np.arange(n, dtype=np.int64)) * 1e-9


class _Base:
    """`sample` and `preview` from the offsets: subclasses implement `_offset(dt_s) -> (6,)` for
    one time and may implement `_offsets(dt_s (n,)) -> (n, 6)`, the same arithmetic element by
    element (bit for bit: the tests compare it with `sample` for every k), so a preview costs a
    few array operations instead of n Python calls."""

    base: np.ndarray
    t0_ns: int

    def sample(self, t_ns: int) -> np.ndarray:
        return self.base + self._offset((int(t_ns) - self.t0_ns) * 1e-9)

    def preview(self, t_ns: int, dt_ns: int, n: int) -> np.ndarray:
        return self.base + self._offsets(_rel_s(t_ns, dt_ns, n, self.t0_ns))

    def _offset(self, s: float) -> np.ndarray:
        raise NotImplementedError

    def _offsets(self, s: np.ndarray) -> np.ndarray:
        """Offsets (n, 6) at the relative times `s` (n,) s; default: `_offset` per time."""
        out = np.empty((len(s), 6))
        for k, sk in enumerate(s.tolist()):
            out[k] = self._offset(sk)
        return out


class Hold(_Base):
    """A constant pose (m, rad)."""

    constant = True  # the Reference protocol's optional flag: sample once, reuse
    def __init__(self, pose: Sequence[float] = NEUTRAL_POSE) -> None:
        self.base = _base(pose)
        self.t0_ns = 0
        self._zero = np.zeros(6)

    def _offset(self, s: float) -> np.ndarray:
        return self._zero

    def sample(self, t_ns: int) -> np.ndarray:
        return self.base.copy()

    def preview(self, t_ns: int, dt_ns: int, n: int) -> np.ndarray:
        return np.repeat(self.base[None, :], n, axis=0)


class Step(_Base):
    """`amplitude` (m or rad) added on `axis` from `t0_ns` on."""

    def __init__(
        self, axis: str | int, amplitude: float, t0_ns: int = 0,
        base_pose: Sequence[float] = NEUTRAL_POSE,
    ) -> None:
        self.base = _base(base_pose)
        self.t0_ns = int(t0_ns)
        self._d = np.zeros(6)
        self._d[axis_index(axis)] = float(amplitude)
        self._zero = np.zeros(6)

    def _offset(self, s: float) -> np.ndarray:
        return self._d if s >= 0.0 else self._zero

    def _offsets(self, s: np.ndarray) -> np.ndarray:
        return np.where((s >= 0.0)[:, None], self._d, self._zero)


def time_optimal_profile(distance: float, v_max: float, a_max: float, t: float) -> float:
    """Position (same unit as `distance`) at t s of the rest-to-rest time-optimal move.

    |acceleration| ≤ a_max, |velocity| ≤ v_max: accelerate, cruise (if v_max is reached), brake.
    """
    if t <= 0.0 or distance == 0.0:
        return 0.0
    sgn = 1.0 if distance > 0 else -1.0
    d = abs(distance)
    v_peak = min(v_max, math.sqrt(d * a_max))
    t_acc = v_peak / a_max
    d_acc = 0.5 * a_max * t_acc * t_acc
    t_cruise = (d - 2.0 * d_acc) / v_peak
    t_end = 2.0 * t_acc + t_cruise
    if t >= t_end:
        return distance
    if t < t_acc:
        x = 0.5 * a_max * t * t
    elif t < t_acc + t_cruise:
        x = d_acc + v_peak * (t - t_acc)
    else:
        r = t_end - t
        x = d - 0.5 * a_max * r * r
    return sgn * x


def time_optimal_duration(distance: float, v_max: float, a_max: float) -> float:
    """Duration of `time_optimal_profile`, s."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    v_peak = min(v_max, math.sqrt(d * a_max))
    return 2.0 * v_peak / a_max + (d - v_peak * v_peak / a_max) / v_peak


class ShapedStep(_Base):
    """A step of `amplitude` on `axis` at `t0_ns`, through the time-optimal profile.

    accel_max: m/s² (rad/s² for angles); vel_max: m/s (rad/s). Both must be positive.
    """

    def __init__(
        self, axis: str | int, amplitude: float, accel_max: float, vel_max: float,
        t0_ns: int = 0, base_pose: Sequence[float] = NEUTRAL_POSE,
    ) -> None:
        if not (accel_max > 0 and vel_max > 0):
            raise ValueError(f"accel_max and vel_max must be positive (got {accel_max}, {vel_max})")
        self.base = _base(base_pose)
        self.t0_ns = int(t0_ns)
        self._i = axis_index(axis)
        self.amplitude = float(amplitude)
        self.accel_max = float(accel_max)
        self.vel_max = float(vel_max)
        self.duration_s = time_optimal_duration(self.amplitude, self.vel_max, self.accel_max)

    def _offset(self, s: float) -> np.ndarray:
        d = np.zeros(6)
        d[self._i] = time_optimal_profile(self.amplitude, self.vel_max, self.accel_max, s)
        return d

    def _offsets(self, s: np.ndarray) -> np.ndarray:
        d = np.zeros((len(s), 6))
        a, v, acc = self.amplitude, self.vel_max, self.accel_max
        d[:, self._i] = [time_optimal_profile(a, v, acc, sk) for sk in s.tolist()]
        return d


class Sine(_Base):
    """amplitude·sin(2π·frequency_hz·(t - t0) + phase_rad) on `axis` for t ≥ t0, 0 before."""

    def __init__(
        self, axis: str | int, amplitude: float, frequency_hz: float, phase_rad: float = 0.0,
        t0_ns: int = 0, base_pose: Sequence[float] = NEUTRAL_POSE,
    ) -> None:
        if not frequency_hz > 0:
            raise ValueError(f"frequency_hz must be positive (got {frequency_hz})")
        self.base = _base(base_pose)
        self.t0_ns = int(t0_ns)
        self._i = axis_index(axis)
        self.amplitude = float(amplitude)
        self._w = 2.0 * math.pi * float(frequency_hz)
        self._phase = float(phase_rad)

    def _offset(self, s: float) -> np.ndarray:
        d = np.zeros(6)
        if s >= 0.0:
            d[self._i] = self.amplitude * math.sin(self._w * s + self._phase)
        return d

    def _offsets(self, s: np.ndarray) -> np.ndarray:
        # math.sin per time, as `_offset`: numpy's vectorised sin need not round like libm's
        d = np.zeros((len(s), 6))
        a, w, ph, sin = self.amplitude, self._w, self._phase, math.sin
        d[:, self._i] = [a * sin(w * sk + ph) if sk >= 0.0 else 0.0 for sk in s.tolist()]
        return d

    def preview(self, t_ns: int, dt_ns: int, n: int) -> np.ndarray:
        """`_Base.preview` with the relative times as Python floats (`_rel_s`'s int → float
        rounding, without its array round trip): the MPC asks for one every cycle."""
        t, dt, t0 = int(t_ns), int(dt_ns), self.t0_ns
        a, w, ph, sin = self.amplitude, self._w, self._phase, math.sin
        d = np.zeros((n, 6))
        d[:, self._i] = [a * sin(w * sk + ph) if sk >= 0.0 else 0.0
                         for sk in [(t - t0 + dt * k) * 1e-9 for k in range(n)]]
        d += self.base  # = base + d (IEEE addition commutes, signed zeros included)
        return d


def _quintic(tau: float) -> float:
    """s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ on [0, 1]: s' = s'' = 0 at both ends."""
    tau = min(max(tau, 0.0), 1.0)
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


class BezierSwing(_Base):
    """Swing from A = base + start_x along +X to C = A + chord, arching `arch_m` up (+Z).

    chord_m: |AC| (paper 0.32 m); arch_m: the curve's furthest distance from AC (paper 0.08 m);
    duration_ns: A → C (paper 3 s); start_x_m: A's X offset from the base pose (default -chord/2,
    so the swing is centred on the base pose). Holds A before t0 and C after the swing.
    """

    def __init__(
        self, chord_m: float = 0.32, arch_m: float = 0.08, duration_ns: int = 3_000_000_000,
        t0_ns: int = 0, start_x_m: float | None = None,
        base_pose: Sequence[float] = NEUTRAL_POSE,
    ) -> None:
        if not (chord_m > 0 and arch_m >= 0 and duration_ns > 0):
            raise ValueError("chord_m and duration_ns must be positive, arch_m not negative")
        self.base = _base(base_pose)
        self.t0_ns = int(t0_ns)
        self.chord_m = float(chord_m)
        self.arch_m = float(arch_m)
        self.duration_s = int(duration_ns) * 1e-9
        self._x0 = -0.5 * self.chord_m if start_x_m is None else float(start_x_m)
        self._h = self.arch_m / 0.75  # control-point height giving a peak of arch_m at s = ½

    def curve(self, s: float) -> tuple[float, float]:
        """(x, z) offsets of the Bezier at parameter s ∈ [0, 1], m."""
        u = 1.0 - s
        x = self._x0 + self.chord_m * (3.0 * u * s * s + s * s * s)
        z = self._h * 3.0 * u * s
        return x, z

    def _offset(self, s_time: float) -> np.ndarray:
        x, z = self.curve(_quintic(s_time / self.duration_s))
        d = np.zeros(6)
        d[0] = x
        d[2] = z
        return d

    def _offsets(self, s_time: np.ndarray) -> np.ndarray:
        # `_offset` as array arithmetic, operation for operation (so rounding for rounding)
        tau = np.minimum(np.maximum(s_time / self.duration_s, 0.0), 1.0)
        s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        u = 1.0 - s
        d = np.zeros((len(s), 6))
        d[:, 0] = self._x0 + self.chord_m * (3.0 * u * s * s + s * s * s)
        d[:, 2] = self._h * 3.0 * u * s
        return d


class PreMove:
    """`start_pose` until t0, a quintic rest-to-rest move to `inner.sample(t1_ns)` over
    [t0_ns, t1_ns], then `inner` itself (which should be at rest at t1 for a smooth joint)."""

    def __init__(
        self, inner: Reference, t0_ns: int, t1_ns: int,
        start_pose: Sequence[float] = NEUTRAL_POSE,
    ) -> None:
        if not int(t1_ns) > int(t0_ns):
            raise ValueError(f"t1_ns must be after t0_ns (got {t0_ns} .. {t1_ns})")
        self.inner = inner
        self.t0_ns = int(t0_ns)
        self.t1_ns = int(t1_ns)
        self.start = _base(start_pose)
        self._delta = np.asarray(inner.sample(self.t1_ns), dtype=float) - self.start
        self._span_s = (self.t1_ns - self.t0_ns) * 1e-9

    def sample(self, t_ns: int) -> np.ndarray:
        t = int(t_ns)
        if t >= self.t1_ns:
            return self.inner.sample(t)
        return self.start + _quintic((t - self.t0_ns) * 1e-9 / self._span_s) * self._delta

    def preview(self, t_ns: int, dt_ns: int, n: int) -> np.ndarray:
        t_ns, dt_ns = int(t_ns), int(dt_ns)
        if dt_ns <= 0:  # times not increasing: no prefix/suffix split
            out = np.empty((n, 6))
            for k in range(n):
                out[k] = self.sample(t_ns + k * dt_ns)
            return out
        # the times before t1 are a prefix (the move), the rest is the inner reference
        k1 = min(n, max(0, -(-(self.t1_ns - t_ns) // dt_ns)))
        out = np.empty((n, 6))
        if k1:
            tau = np.minimum(np.maximum(_rel_s(t_ns, dt_ns, k1, self.t0_ns) / self._span_s, 0.0),
                             1.0)
            q = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))  # _quintic
            out[:k1] = self.start + q[:, None] * self._delta
        if k1 < n:
            out[k1:] = self.inner.preview(t_ns + k1 * dt_ns, dt_ns, n - k1)
        return out
