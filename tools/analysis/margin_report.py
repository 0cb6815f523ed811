"""`measure_margins`: identify every configured loop of a scenario and tabulate its margins.

The identification's settings are owned by tools/analysis/margin.toml (validated at load); the
run is the scenario's own plan (`tools.assembly.plan_run`, so `--set` reaches firmware, plant and
scenario alike) with the table's scenario overrides first. Excitation and recording:
tools/analysis/excite.py; estimator and margins: tools/analysis/loop_margin.py.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hal.config import Table, apply_overrides, load_toml
from tools.analysis.excite import Channel, excite_run
from tools.analysis.loop_margin import (
    DIRECTIONS,
    design_multisine,
    frequency_response,
    margins,
    unexcited_peak,
)
from tools.assembly import plan_run
from tools.errors import UsageError
from tools.scenarios.speed_bumps import LEG_NAMES

CONFIG_PATH = Path(__file__).with_name("margin.toml")


@dataclass(frozen=True)
class MarginConfig:
    scenario_overrides: tuple[str, ...]
    start_s: float
    period_ticks: int
    periods: int
    f_lo_hz: float
    f_hi_hz: float
    lines_per_decade: int
    legs: tuple[int, ...]
    directions: tuple[str, ...]
    rms_force_n: float
    rms_moment_nm: float
    max_rel_std: float
    cycle_search_from_hz: float
    seed: int


def load_config(overrides: Sequence[str] = (), path: Path = CONFIG_PATH) -> MarginConfig:
    """tools/analysis/margin.toml after `overrides` (KEY=VALUE), validated."""
    doc = apply_overrides(load_toml(path), overrides, str(path))
    t = Table(doc, str(path))
    c = MarginConfig(
        scenario_overrides=t.strs("scenario_overrides"),
        start_s=t.float("start_s", "s", positive=True, max=60.0),
        period_ticks=t.int("period_ticks", "ticks", min=16, max=100_000),
        periods=t.int("periods", "", min=2, max=100),
        f_lo_hz=t.float("f_lo_hz", "Hz", positive=True),
        f_hi_hz=t.float("f_hi_hz", "Hz", positive=True),
        lines_per_decade=t.int("lines_per_decade", "", min=1, max=1000),
        legs=tuple(int(x) for x in t.floats("legs", "", min=0, max=3)),
        directions=t.strs("directions"),
        rms_force_n=t.float("rms_force_n", "N", positive=True, max=500.0),
        rms_moment_nm=t.float("rms_moment_nm", "N m", positive=True, max=200.0),
        max_rel_std=t.float("max_rel_std", "", positive=True),
        cycle_search_from_hz=t.float("cycle_search_from_hz", "Hz", nonneg=True),
        seed=t.int("seed", "", min=0),
    )
    bad = [d for d in c.directions if d not in DIRECTIONS]
    if bad:
        raise t.error("directions", f"unknown {bad} (known: {', '.join(DIRECTIONS)})")
    if not c.legs or not c.directions:
        raise t.error("legs", "need at least one leg and one direction")
    t.done()
    return c


def measure_margins(scenario: str, overrides: Sequence[str], cfg: MarginConfig,
                    seed: int = 1, controller: str = "mpc") -> dict[str, Any]:
    """Identify L per (leg, direction); margins and ground-truth figures, JSON-able."""
    plan0 = plan_run(scenario, controller, overrides, None, list(cfg.scenario_overrides))
    period_s = plan0.profile.period_s
    duration = cfg.start_s + cfg.periods * cfg.period_ticks * period_s + period_s
    plan = plan_run(scenario, controller, overrides, duration, list(cfg.scenario_overrides))
    n_legs = len(plan.setup.missions)
    if max(cfg.legs) >= n_legs:
        raise UsageError(f"scenario '{scenario}' has {n_legs} leg(s): legs {list(cfg.legs)} "
                         f"(set --ident legs=[...])")
    channels = [Channel(leg, DIRECTIONS.index(d)) for leg in cfg.legs for d in cfg.directions]
    rms = [cfg.rms_force_n if ch.direction < 3 else cfg.rms_moment_nm for ch in channels]
    sig = design_multisine(len(channels), cfg.period_ticks, 1.0 / period_s, cfg.f_lo_hz,
                           cfg.f_hi_hz, rms, cfg.lines_per_decade, cfg.seed)
    rec = excite_run(plan, seed, channels, sig, cfg.start_s, cfg.periods)
    exc = rec.excitation
    loops = []
    all_lines = [b for ln in sig.lines for b in ln]
    for c, ch in enumerate(channels):
        u, e = exc.wrench(ch.leg, ch.direction, exc.start_tick)
        if not (np.isfinite(u).all() and np.isfinite(e).all()):
            raise RuntimeError(f"{ch.name}: command frames missing in the excited window")
        f = sig.freqs_hz(c)
        L, rel = frequency_response(u, e, sig.n_period, sig.lines[c])
        ok = ~(rel > cfg.max_rel_std)  # lines the periods agree on (nan: one period only)
        m = margins(f[ok], L[ok])
        peak_bin, peak_ratio = unexcited_peak(u, e, sig.n_period, all_lines, sig.lines[c],
                                              from_bin=round(cfg.cycle_search_from_hz / sig.df_hz))
        loops.append({
            "leg": LEG_NAMES[ch.leg] if ch.leg < len(LEG_NAMES) else str(ch.leg),
            "direction": DIRECTIONS[ch.direction],
            **m.as_dict(),
            "lines_used": int(ok.sum()),
            "unexcited_peak_hz": peak_bin * sig.df_hz,
            "unexcited_peak_ratio": peak_ratio,
            "small_signal": peak_ratio < 1.0,
            "freq_hz": [float(x) for x in f],
            "mag_db": [float(20 * np.log10(abs(x))) for x in L],
            "phase_deg": [float(np.degrees(np.angle(x))) for x in L],
            "rel_std": [float(x) for x in rel],
        })
    return {
        "scenario": scenario, "overrides": list(overrides), "seed": seed,
        "final_mode": rec.final_mode,
        "plate_lateral_std_mps": rec.plate_lateral_std_mps,
        "body_rate_std_radps": rec.body_rate_std_radps,
        "plate_lateral_peak_hz": rec.lateral_peak_hz,
        "loops": loops,
    }


def table_lines(result: dict[str, Any]) -> list[str]:
    """One line per loop: crossover, phase margin, gain margin, modulus margin."""
    out = [f"{'loop':10s} {'f_c Hz':>8s} {'PM deg':>8s} {'f_180 Hz':>9s} {'GM dB':>7s} "
           f"{'min|1+L|':>9s} {'at Hz':>6s}  note"]
    for lp in result["loops"]:
        fc = lp["gain_crossovers_hz"]
        f180 = lp["phase_crossovers_hz"]
        pm, gm = lp["phase_margin_deg"], lp["gain_margin_db"]
        i_pm = lp["phase_margins_deg"].index(pm) if pm is not None else None
        i_gm = lp["gain_margins_db"].index(gm) if gm is not None else None
        out.append(
            f"{lp['leg'] + '.' + lp['direction']:10s} "
            f"{_num(fc[i_pm] if i_pm is not None else None, 8, 1)} {_num(pm, 8, 1)} "
            f"{_num(f180[i_gm] if i_gm is not None else None, 9, 1)} {_num(gm, 7, 1)} "
            f"{lp['modulus_margin']:9.3f} {lp['modulus_margin_hz']:6.1f}  "
            + ("" if lp["small_signal"] else
               f"NOT small-signal: a line at {lp['unexcited_peak_hz']:.1f} Hz nobody excites is "
               f"{lp['unexcited_peak_ratio']:.1f}x the excitation (self-sustained cycle?)"))
    lat = ", ".join(f"{v:.3f}" for v in result["plate_lateral_std_mps"])
    out.append(f"plate lateral velocity std (m/s): {lat} (dominant "
               f"{result['plate_lateral_peak_hz']:.1f} Hz); final mode {result['final_mode']}")
    return out


def _num(v: float | None, w: int, d: int) -> str:
    return f"{'-':>{w}s}" if v is None else f"{v:{w}.{d}f}"
