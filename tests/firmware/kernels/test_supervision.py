"""firmware/kernels/supervision.py (via `SensorChecks(compiled=True)`) against the numpy reference
`SensorChecks(compiled=False)`: the same readings give the same verdicts, reasons, masks, run
counts and residuals, cycle after cycle.

Tolerance: exact (the kernel does the reference's IEEE operations in the same order). Inputs:
seeded random walks of 2 legs × 6 struts with every rule provoked (a stuck encoder, a length
jump, a frozen load cell, a strut not following its command), invalid readings, NaN, FORCE
switched on and off, a braked leg, and the delay-free force tracker.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from firmware.params import load_params
from firmware.supervisor import SensorChecks
from hal.codec import load_protocol

T = 0.003
LEGS = 2
_TPDO = load_protocol().message("CYL1_TPDO").spec
QL, QF = _TPDO.signal("strut_length").scale, _TPDO.signal("strut_force").scale  # m, N


def _pair(**kw):
    p = load_params()
    sv = replace(p.supervision, **kw)
    lag = p.controllers.control.actuator_lag_s
    return [SensorChecks(sv, LEGS, T, QL, QF, lag, braked_legs=(1,), compiled=c)
            for c in (True, False)]


def _state(c: SensorChecks) -> dict[str, np.ndarray]:
    out = {"suspect": c.suspect, "leg_suspect": c.leg_suspect}
    for name in ("stuck", "frozen_cell"):
        d = getattr(c, name)
        out |= {f"{name}.{a}": getattr(d, a) for a in ("run", "max_run", "bad", "_prev")}
    out |= {f"consistency.{a}": getattr(c.consistency, a)
            for a in ("bad", "residual", "_l", "_v", "_was_valid")}
    out |= {"inconsistent.count": c.inconsistent.count, "inconsistent.out": c.inconsistent.out}
    out |= {f"tracking.{a}": getattr(c.tracking, a)
            for a in ("predicted", "residual", "run", "max_run", "bad", "_hist")}
    return {k: np.array(v, copy=True) for k, v in out.items()}


def _drive(pair, seed: int, cycles: int = 400):
    """Feed both the same readings; yield (cycle, verdicts) after each update."""
    rng = np.random.default_rng(seed)
    n = 6 * LEGS
    length = 0.8 + rng.normal(0, 0.01, n)
    force = rng.normal(-100.0, 30.0, n)
    cmd = force.copy()
    for k in range(cycles):
        vel = rng.normal(0, 0.02, n) * (rng.random(n) < 0.8)  # some struts at rest
        length = length + vel * T + rng.normal(0, 2e-7, n)
        force = force + rng.normal(0, 2.0, n)
        cmd = cmd + rng.normal(0, 5.0, n)
        l_read, f_read = length.copy(), force.copy()
        if 50 <= k < 80 or 100 <= k < 130:
            l_read[3] = 0.8  # a stuck encoder while its velocity moves (judged only when forced)
        if k in (120, 121, 122, 300):
            l_read[7] += 0.01  # length jumps: the velocity disagrees
        if 150 <= k < 260:
            f_read[2] = -100.0  # a frozen load cell
        if 200 <= k < 260:
            f_read[4] = cmd[4] + 400.0  # a strut that does not follow its command
        if k == 333:
            l_read[0] = np.nan
        valid = rng.random(n) > 0.05
        if k == 90:
            for c in pair:
                c.activate()
        if k == 280:
            for c in pair:
                c.stop_forcing()
        if k == 320:
            for c in pair:
                c.activate()
        out = []
        for c in pair:
            for i in range(LEGS):
                v = slice(6 * i, 6 * i + 6)
                c.load(i, l_read[v], np.where(np.isnan(vel[v]), 0, vel[v]), f_read[v],
                       valid[v], cmd[v])
            out.append(c.update())
        yield k, out


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("delay", [None, 0])
def test_the_kernel_gives_the_references_verdicts_and_state_every_cycle(seed, delay):
    kw = {} if delay is None else {"force_delay_cycles": delay}
    pair = _pair(**kw)
    fired_any = False
    for k, (got, want) in _drive(pair, seed):
        assert got == want, f"cycle {k}: fired {got} != {want}"
        fired_any = fired_any or want
        a, b = (_state(c) for c in pair)
        for name in b:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f"cycle {k}: {name}")
        assert pair[0].fault == pair[1].fault, f"cycle {k}"
    assert fired_any and pair[1].fault  # the corpus provokes the rules
    assert pair[1].tracking.max_run.max() > 0 and pair[1].stuck.max_run.max() > 0


def test_every_rule_is_named_by_the_kernel_as_by_the_reference():
    """Each rule alone: the first reason is the same (and the one provoked)."""
    cases = {"encoder stuck": {}, "disagree": {}, "frozen": {}, "force does not follow": {}}
    for what in cases:
        pair = _pair()
        rng = np.random.default_rng(5)
        n = 6 * LEGS
        length, force = np.full(n, 0.8), np.full(n, -100.0)
        for c in pair:
            c.activate()
        for k in range(200):
            vel = np.full(n, 0.02)
            length = length + vel * T
            force = force + rng.normal(0, 2.0, n)
            lr, fr, cmd = length.copy(), force.copy(), force.copy()
            if what == "encoder stuck" and k > 20:
                lr[1] = 0.8
                vel[1] = 0.02
                length[1] = 0.8 - 0.02 * T  # keeps the length-rate story consistent
            if what == "disagree" and k > 20:
                lr[1] += 0.001 * (k % 2)
            if what == "frozen" and k > 20:
                fr[1] = -100.0
            if what == "force does not follow" and k > 20:
                fr[1] = cmd[1] + 500.0
            for c in pair:
                for i in range(LEGS):
                    v = slice(6 * i, 6 * i + 6)
                    c.load(i, lr[v], vel[v], fr[v], np.ones(6, bool), cmd[v])
                c.update()
        assert pair[1].fault, what
        assert what.split()[0] in pair[1].fault or what in pair[1].fault, pair[1].fault
        assert pair[0].fault == pair[1].fault
