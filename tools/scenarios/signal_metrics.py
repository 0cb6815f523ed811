"""Signal metrics shared by the scenarios: step response, sine fit, tracking error.

Pure functions of sampled arrays (time in s, values in SI), so that `wheelleg run` and
`wheelleg log report` compute the same numbers from the same log.
"""

from __future__ import annotations

import math

import numpy as np


def step_metrics(t: np.ndarray, y: np.ndarray, t0: float, amplitude: float) -> dict[str, float]:
    """Rise time 10-90 % (s), overshoot (%), steady-state relative error (%) of a step response.

    `y` is the response measured from its value before the step; the steady state is the mean of the
    last 10 % of the samples (at least 20). The steady-state error is signed like the paper's
    Table 2 (negative = short of the target). What the response does not show is absent: no rise
    time if it never reached 90 %, nothing without samples after the step.
    """
    after = t >= t0
    ts, ys = t[after], y[after] / amplitude
    if not ys.size:
        return {}
    out: dict[str, float] = {}
    i10 = np.flatnonzero(ys >= 0.1)
    i90 = np.flatnonzero(ys >= 0.9)
    if i10.size and i90.size:
        out["rise_time_s"] = float(ts[i90[0]] - ts[i10[0]])
    n_tail = max(20, ys.size // 10)
    out["overshoot_pct"] = max(0.0, float(np.max(ys)) - 1.0) * 100.0
    out["steady_state_error_pct"] = (float(np.mean(ys[-n_tail:])) - 1.0) * 100.0
    return out


def sine_fit(t: np.ndarray, y: np.ndarray, freq_hz: float) -> tuple[float, float, float]:
    """Least-squares fit y ~ a sin(wt) + b cos(wt) + c; returns (amplitude, phase_rad, offset).

    The phase is that of `amplitude * sin(w t + phase)`.
    """
    w = 2.0 * math.pi * freq_hz
    X = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(X, y, rcond=None)
    return float(math.hypot(a, b)), float(math.atan2(b, a)), float(c)


def sine_metrics(
    t: np.ndarray, y: np.ndarray, ref: np.ndarray, freq_hz: float, settle_s: float
) -> dict[str, float]:
    """Amplitude error (response minus reference, signal's unit) and delay (s, + = lag).

    Both signals are fitted at the known frequency over whole periods after `settle_s`.
    """
    period = 1.0 / freq_hz
    keep = t >= t[0] + settle_s
    t_k = t[keep]
    n_periods = math.floor((t_k[-1] - t_k[0]) / period) if t_k.size > 1 else 0
    if n_periods < 1:
        return {}  # not one whole period after settling: nothing to fit
    window = t_k <= t_k[0] + n_periods * period
    tw = t_k[window]
    a_y, ph_y, _ = sine_fit(tw, y[keep][window], freq_hz)
    a_r, ph_r, _ = sine_fit(tw, ref[keep][window], freq_hz)
    dphi = (ph_r - ph_y + math.pi) % (2.0 * math.pi) - math.pi
    return {
        "amplitude_error": a_y - a_r,
        "amplitude_ref": a_r,
        "delay_s": dphi / (2.0 * math.pi * freq_hz),
    }


def tracking_error(ref: np.ndarray, actual: np.ndarray) -> dict[str, float]:
    """Max and RMS of the Euclidean error between two (n, k) trajectories, plus the signed
    per-axis error of largest magnitude (as the paper's "-0.3 mm"); {} for empty ones."""
    err = actual - ref
    if not err.size:
        return {}
    norm = np.linalg.norm(err, axis=1)
    flat = err.reshape(-1)
    return {
        "max_error_m": float(norm.max()),
        "rms_error_m": float(np.sqrt(np.mean(norm**2))),
        "max_axis_error_m": float(flat[int(np.argmax(np.abs(flat)))]),
    }


def interp_rows(t_src: np.ndarray, rows: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of `rows` (n, k) from `t_src` onto `t_dst`."""
    return np.column_stack([np.interp(t_dst, t_src, rows[:, j]) for j in range(rows.shape[1])])


def force_error(actual: np.ndarray, reference: np.ndarray | float) -> dict[str, float]:
    """RMS and max |actual - reference| (N) and both as % of the reference's median magnitude
    (a leg with no target passes its own mean: the figures are then its variation about it).
    Empty input, or a zero reference for the %, gives no key (absent, never NaN)."""
    err = np.asarray(actual, float) - reference
    if err.size == 0:
        return {}
    rms, mx = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    out = {"rms_n": rms, "max_n": mx}
    ref = float(np.median(np.abs(np.broadcast_to(reference, err.shape))))
    if ref > 0.0:
        out |= {"rms_pct": 100.0 * rms / ref, "max_pct": 100.0 * mx / ref}
    return out


def sample_durations(t: np.ndarray) -> np.ndarray:
    """Each sample's share of time (s): the step to the next sample, the last one repeating the
    one before (so a uniformly sampled run of n samples at dt spans n·dt)."""
    if t.size < 2:
        return np.zeros_like(t, dtype=float)
    dt = np.diff(t)
    return np.append(dt, dt[-1])


def time_where(t: np.ndarray, mask: np.ndarray) -> float:
    """Total time (s) the boolean `mask` (per sample of `t`, s) is true."""
    return float(np.sum(sample_durations(t)[np.asarray(mask, bool)]))


def worst_window(
    t: np.ndarray, x: np.ndarray, window_s: float, valid: np.ndarray | None = None
) -> dict[str, float]:
    """The `window_s` window of `x` (uniformly sampled at `t`, s) with the largest standard
    deviation, among windows whose every sample is `valid`: its std (x's unit), start (s) and
    dominant frequency (Hz: the largest peak of the Hann-windowed, zero-padded spectrum of the
    window's samples about their mean). No window fits: {} (absent, never NaN)."""
    if t.size < 2:
        return {}
    dt = float(np.median(np.diff(t)))
    n = round(window_s / dt)
    ok = np.ones(t.size, bool) if valid is None else np.asarray(valid, bool)
    if n < 2 or t.size < n:
        return {}
    # rolling sums: std of every window of n samples, O(len) with cumulative sums
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    c2 = np.concatenate([[0.0], np.cumsum(x * x)])
    cbad = np.concatenate([[0], np.cumsum(~ok)])
    s1, s2 = c1[n:] - c1[:-n], c2[n:] - c2[:-n]
    var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    usable = (cbad[n:] - cbad[:-n]) == 0
    if not usable.any():
        return {}
    var[~usable] = -1.0
    i = int(np.argmax(var))
    w = x[i:i + n] - np.mean(x[i:i + n])
    spec = np.abs(np.fft.rfft(w * np.hanning(n), 8 * n))
    freqs = np.fft.rfftfreq(8 * n, dt)
    spec[0] = 0.0
    return {"std": float(np.sqrt(var[i])), "from_s": float(t[i]),
            "freq_hz": float(freqs[int(np.argmax(spec))])}


def saturated_time(t: np.ndarray, command: np.ndarray, limit_n: float, within_n: float) -> float:
    """Time (s) any column of `command` (n, k) strut forces, N, sampled at `t`, s, has |value|
    within `within_n` of the force limit `limit_n` (the solver's bound is met to its tolerance,
    not exactly)."""
    return time_where(t, (np.abs(command) >= limit_n - within_n).any(axis=1))
