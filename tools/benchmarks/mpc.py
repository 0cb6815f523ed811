"""MPC benchmarks: one Eq. (13) solve on the real Stewart model (median/p99 µs, iterations).

Each case runs a closed loop on the nominal plant (re-linearised every cycle, 0.5 ms, a pitch
sine plus an X sine as reference) so the QPs differ from call to call like in a run; the timed
call is `Mpc.solve` (condensing + piqp), and, separately, linearisation + discretisation + solve.
"per leg" times what the firmware's controller does each 3 ms cycle (the lag model: linearise,
the exact holds over T and the dead time, x0 over the dead time, condense, piqp) on the compiled
kernels and on the numpy reference in the same run, with their ratio.
"""

from __future__ import annotations

import numpy as np

from firmware.dynamics import inverse_dynamics
from firmware.estimator import LegEstimate
from firmware.leg_controller import LegController
from firmware.model import continuous_model, discretize
from firmware.mpc import Mpc, MpcParams
from firmware.params import load_params
from firmware.references import Sine
from tools.benchmarks.timing import measure

NAME = "mpc"
HELP = "MPC solve (Eq. 13, piqp) on the Stewart model: Np=5 Nc=1,2,4 and Np=10 Nc=2"

DT = 0.5e-3
DT_NS = 500_000


def _trajectory(p: MpcParams, n: int):
    """(models, states, previews, u_prevs) of a closed loop of n cycles on the nominal plant."""
    fp = load_params()
    geom, plate = fp.geometry, fp.plate
    ref_x = Sine("x", 0.01, 3.0)
    ref_p = Sine("pitch", 0.05, 2.0)
    q, nu = geom.neutral_pose(), np.zeros(6)
    u = inverse_dynamics(geom, plate, q, nu, np.zeros(6))
    mpc = Mpc(p)
    out = []
    for k in range(n):
        md = discretize(continuous_model(geom, plate, q, nu), DT)
        x = np.concatenate([q, nu])
        t = (k + 1) * DT_NS
        pv = ref_x.preview(t, DT_NS, p.np)
        pv[:, 4] = ref_p.preview(t, DT_NS, p.np)[:, 4]
        out.append((md, x.copy(), pv, u.copy()))
        u = mpc.solve(md, x, pv, u).u
        x = md.Ad @ x + md.Bd @ u + md.cd
        q, nu = x[:6], x[6:]
    return out, (geom, plate)


def _case(p: MpcParams, repeat: int) -> dict[str, dict]:
    traj, (geom, plate) = _trajectory(p, 200)
    mpc = Mpc(p)
    i = [0]
    iters: list[int] = []
    piqp_s: list[float] = []

    def solve() -> None:
        md, x, pv, u = traj[i[0] % len(traj)]
        i[0] += 1
        r = mpc.solve(md, x, pv, u)
        iters.append(r.iterations)
        piqp_s.append(r.solve_time_s)

    fig = measure(solve, repeat=repeat, warmup=50)
    fig["iterations_median"] = float(np.median(iters))
    fig["piqp_median_us"] = float(np.median(piqp_s) * 1e6)
    fig["full_qp_share"] = mpc.counters["full_qp"] / max(mpc.counters["solves"], 1)
    fig["fallbacks"] = mpc.counters["fallbacks"]

    def lin_solve() -> None:
        _, x, pv, u = traj[i[0] % len(traj)]
        i[0] += 1
        md = discretize(continuous_model(geom, plate, x[:6], x[6:]), DT)
        mpc.solve(md, x, pv, u)

    fig2 = measure(lin_solve, repeat=max(repeat // 4, 50), warmup=20)
    return {"solve": fig, "linearise+solve": fig2}


def _per_leg(repeat: int) -> dict[str, dict]:
    """The controller's MPC path of one leg at 3 ms, compiled and reference, same inputs."""
    fp = load_params()
    g = fp.geometry
    rng = np.random.default_rng(0)
    states = []
    for _ in range(200):
        pose = g.neutral_pose() + rng.normal(0, [2e-3] * 3 + [5e-3] * 3)
        states.append(LegEstimate(pose=pose, twist=rng.normal(0, [0.02] * 3 + [0.1] * 3),
                                  strut_forces=np.full(6, -100.0), support_force=600.0,
                                  wrench_ext=rng.normal(0, [20.0, 20.0, 100.0, 5.0, 5.0, 5.0]),
                                  valid=True))
    out: dict[str, dict] = {}
    for name, compiled in (("compiled", True), ("reference", False)):
        ctrl = LegController(g, fp.plate, fp.controllers, kind="mpc", outer="off",
                             reference=Sine("pitch", 0.05, 2.0), period_s=3e-3, delay_s=1.5e-3,
                             compiled=compiled)
        ctrl.activate(states[0], f_target=600.0)
        k = [0]
        piqp_s: list[float] = []

        def step(ctrl=ctrl, k=k, piqp_s=piqp_s) -> None:
            est = states[k[0] % len(states)]
            k[0] += 1
            ctrl.step(est, k[0] * 3_000_000)
            piqp_s.append(ctrl.last_result.solve_time_s)

        fig = measure(step, repeat=repeat if compiled else max(repeat // 4, 50), warmup=20)
        fig["piqp_median_us"] = float(np.median(piqp_s) * 1e6)
        out[f"per leg, 3 ms, lag model: controller step ({name})"] = fig
    c = out["per leg, 3 ms, lag model: controller step (compiled)"]
    r = out["per leg, 3 ms, lag model: controller step (reference)"]
    c["reference_over_compiled"] = r["median_us"] / c["median_us"]
    return out


def run(quick: bool = False) -> dict[str, dict]:
    repeat = 200 if quick else 2000
    out: dict[str, dict] = _per_leg(repeat)
    for n_p, n_c in ((5, 2), (5, 1), (5, 4), (10, 2)):
        res = _case(MpcParams(np=n_p, nc=n_c), repeat)
        out[f"np{n_p}_nc{n_c} solve"] = res["solve"]
        if (n_p, n_c) == (5, 2):
            out[f"np{n_p}_nc{n_c} linearise+solve"] = res["linearise+solve"]
    # workspace limits tight around the motion: the full QP (σ + 12·Np output rows) every cycle
    q0 = load_params().geometry.neutral_pose()
    tight = MpcParams(y_min=tuple(q0 - 0.011), y_max=tuple(q0 + 0.011))
    out["np5_nc2 solve, output limits active"] = _case(tight, repeat)["solve"]
    return out
