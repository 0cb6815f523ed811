"""Loop-gain identification at the plant input and the stability margins it gives.

The loop is broken where the firmware's strut-force commands meet the drives. Between the two ends
of each leg bus, the plant end's CAN receive path is wrapped with the fault injector's bus wrapper
(`tools.faults.inject.FaultyBus`, plant end): every RPDO frame from the firmware is decoded with
the DBC codec, a known excitation d is added to its force, and the frame is re-encoded with its own
alive counter (valid CRC). Per leg and wrench direction k (X, Y, Z forces; roll, pitch, yaw
moments of the plate, frame A) the excitation acts in wrench space through the leg's Jacobian
(paper Eq. 10, w = J_p u): d_u(t) = a_k(t) J_p⁻¹ e_k, so only w_k is excited. With the firmware's
command u and the drives' input e = u + d, both mapped to w_k = (J_p ·)_k, the loop transfer seen
by that one channel with every other channel closed (loop-at-a-time, input side) is

    L_k(jω) = -U_k(jω) / E_k(jω)                                          (dimensionless)

estimated at the excited lines of a periodic multisine: the spectra of whole periods (after one
transient period) are averaged over periods before the ratio, so noise and the parts of u not
caused by d (terrain, the limit cycle if any) average out where they are not periodic with d.
Channels are excited at once on disjoint lines (interleaved multisine): at a channel's lines every
other channel's excitation is zero, which is exactly loop-at-a-time.

Margins from L on its line grid (`margins`): gain crossovers (|L| = 1, log-interpolated) and the
phase margin 180° + ∠L there; phase crossovers (∠L = -180° mod 360°) and the gain margin -20 log|L|
there; the modulus margin min |1 + L| (the distance of the Nyquist curve to -1, which bounds both).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

DIRECTIONS = ("x", "y", "z", "roll", "pitch", "yaw")
MODE_FORCE = 1


# -- excitation --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Multisine:
    """A periodic multisine of `n_period` samples at `fs_hz`; `lines[c]` are the DFT bins of
    channel c, `amplitude` its per-line amplitude (N or N m), random phases from `seed`."""

    n_period: int
    fs_hz: float
    lines: tuple[tuple[int, ...], ...]
    amplitude: tuple[float, ...]
    phases: tuple[tuple[float, ...], ...]

    @property
    def df_hz(self) -> float:
        return self.fs_hz / self.n_period

    def freqs_hz(self, channel: int) -> np.ndarray:
        return np.asarray(self.lines[channel], dtype=float) * self.df_hz

    def value(self, channel: int, k: int) -> float:
        """Channel `channel` at sample k (periodic in n_period)."""
        n = k % self.n_period
        b = np.asarray(self.lines[channel], dtype=float)
        ph = np.asarray(self.phases[channel])
        return float(self.amplitude[channel] * np.cos(2 * np.pi * b * n / self.n_period + ph).sum())


def design_multisine(
    n_channels: int, n_period: int, fs_hz: float, f_lo_hz: float, f_hi_hz: float,
    rms: Sequence[float], per_decade: int, seed: int,
) -> Multisine:
    """Lines log-spaced at ~`per_decade` per decade between f_lo and f_hi (odd bins, distinct),
    dealt round-robin to the channels; each channel's amplitude gives it the rms asked."""
    if not 0 < f_lo_hz < f_hi_hz < fs_hz / 2:
        raise ValueError(f"need 0 < f_lo < f_hi < fs/2 (got {f_lo_hz}, {f_hi_hz}, fs {fs_hz})")
    df = fs_hz / n_period
    n_want = max(n_channels, round(per_decade * n_channels * math.log10(f_hi_hz / f_lo_hz)))
    # odd bins only: the even ones stay free, where a cycle or a nonlinearity shows
    raw = np.geomspace(f_lo_hz, f_hi_hz, n_want) / df
    grid = np.unique(2 * np.round((raw - 1) / 2).astype(int) + 1)
    grid = grid[grid >= 1]
    if len(grid) < n_channels:
        raise ValueError("period too short for that many channels in the band")
    rng = np.random.default_rng(seed)
    lines = tuple(tuple(int(b) for b in grid[c::n_channels]) for c in range(n_channels))
    amp = tuple(float(r) * math.sqrt(2.0 / len(ln)) for r, ln in zip(rms, lines, strict=True))
    phases = tuple(tuple(float(p) for p in rng.uniform(0, 2 * np.pi, len(ln))) for ln in lines)
    return Multisine(n_period, fs_hz, lines, amp, phases)


# -- estimator ---------------------------------------------------------------------------------
def unexcited_peak(
    u: np.ndarray, e: np.ndarray, n_period: int, excited: Sequence[int], own: Sequence[int],
    skip_periods: int = 1, from_bin: int = 0,
) -> tuple[int, float]:
    """The DFT bin of the largest period-averaged line of u in the excited band that no channel
    excites, and its magnitude over the median line of e at the channel's `own` lines: > 1
    means u carries a line nobody excites that is larger than the drives' excited input (a
    self-sustained oscillation), and L from this run is not the small-signal loop. Bins below
    `from_bin` are not searched (the body's slow sway is a disturbance there, not a cycle)."""
    n_per = len(u) // n_period - skip_periods
    s = skip_periods * n_period

    def spec(x: np.ndarray) -> np.ndarray:
        return np.abs(np.fft.rfft(np.reshape(x[s:s + n_per * n_period], (n_per, n_period)),
                                  axis=1)).mean(axis=0)

    U, E = spec(u), spec(e)
    mask = np.zeros(len(U), dtype=bool)
    mask[max(min(excited), from_bin):max(excited) + 1] = True
    mask[list(excited)] = False
    if not mask.any():
        return 0, 0.0
    j = int(np.flatnonzero(mask)[np.argmax(U[mask])])
    return j, float(U[j] / np.median(E[list(own)]))


def frequency_response(
    u: np.ndarray, e: np.ndarray, n_period: int, lines: Sequence[int], skip_periods: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """L = -U/E at `lines` from samples u, e (one channel), period-averaged spectra after
    `skip_periods` transient periods. Returns (L, rel_std): rel_std is the standard error of
    L from the period-to-period scatter of U/E (nan with fewer than two periods)."""
    n_per = len(u) // n_period - skip_periods
    if n_per < 1:
        raise ValueError(f"need more than {skip_periods} whole periods of {n_period} samples")
    s = skip_periods * n_period
    U = np.fft.rfft(np.reshape(u[s:s + n_per * n_period], (n_per, n_period)), axis=1)[:, lines]
    E = np.fft.rfft(np.reshape(e[s:s + n_per * n_period], (n_per, n_period)), axis=1)[:, lines]
    L = -U.mean(axis=0) / E.mean(axis=0)
    if n_per < 2:
        return L, np.full(len(lines), np.nan)
    per = -U / E
    rel = np.sqrt((np.abs(per - L) ** 2).sum(axis=0) / (n_per - 1) / n_per) / np.abs(L)
    return L, rel


@dataclass
class Margins:
    """Stability margins of one loop transfer on a frequency grid (Hz, dB, degrees)."""

    gain_crossovers_hz: list[float] = field(default_factory=list)
    phase_margins_deg: list[float] = field(default_factory=list)
    phase_crossovers_hz: list[float] = field(default_factory=list)
    gain_margins_db: list[float] = field(default_factory=list)
    modulus_margin: float = math.nan
    modulus_margin_hz: float = math.nan

    @property
    def phase_margin_deg(self) -> float | None:
        return min(self.phase_margins_deg, key=abs) if self.phase_margins_deg else None

    @property
    def gain_margin_db(self) -> float | None:
        return min(self.gain_margins_db, key=abs) if self.gain_margins_db else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "phase_margin_deg": self.phase_margin_deg, "gain_margin_db": self.gain_margin_db,
            "modulus_margin": self.modulus_margin, "modulus_margin_hz": self.modulus_margin_hz,
            "gain_crossovers_hz": self.gain_crossovers_hz,
            "phase_margins_deg": self.phase_margins_deg,
            "phase_crossovers_hz": self.phase_crossovers_hz,
            "gain_margins_db": self.gain_margins_db,
        }


def margins(f_hz: np.ndarray, L: np.ndarray) -> Margins:
    """Crossovers by linear interpolation in log f of log|L| and of the unwrapped phase."""
    f = np.asarray(f_hz, dtype=float)
    L = np.asarray(L, dtype=complex)
    lf = np.log(f)
    mag = np.log(np.abs(L))
    ph = np.unwrap(np.angle(L))
    out = Margins()
    if len(f) == 0:  # no line the periods agree on: nothing to say
        return out
    for i in range(len(f) - 1):
        m0, m1 = mag[i], mag[i + 1]
        if (m0 >= 0) != (m1 >= 0):
            a = m0 / (m0 - m1)
            fc = math.exp(lf[i] + a * (lf[i + 1] - lf[i]))
            p = ph[i] + a * (ph[i + 1] - ph[i])
            out.gain_crossovers_hz.append(fc)
            out.phase_margins_deg.append(_wrap_deg(math.degrees(p) + 180.0))
        # phase crossings of -180 deg + n 360 deg between the two lines
        lo, hi = sorted((ph[i], ph[i + 1]))
        turns = range(math.ceil((lo + np.pi) / (2 * np.pi)),
                      math.floor((hi + np.pi) / (2 * np.pi)) + 1)
        for n in turns:
            target = -np.pi + 2 * np.pi * n
            if ph[i + 1] == ph[i]:
                continue
            a = (target - ph[i]) / (ph[i + 1] - ph[i])
            if not 0 <= a < 1:
                continue
            out.phase_crossovers_hz.append(math.exp(lf[i] + a * (lf[i + 1] - lf[i])))
            out.gain_margins_db.append(-20 / math.log(10) * (m0 + a * (m1 - m0)))
    d = np.abs(1 + L)
    j = int(np.argmin(d))
    out.modulus_margin, out.modulus_margin_hz = float(d[j]), float(f[j])
    return out


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0
