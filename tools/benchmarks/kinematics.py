"""Benchmark group `kinematics`: IK, warm-started FK along realistic motions, the Jacobian with the
mass and Coriolis matrices, and the LTV model with its zero-order-hold discretisation.

FK is timed the way the firmware calls it: each solve warm-started from the previous pose of a
motion sampled every 0.5 ms (paper's T_s), so the guess is one step behind the truth. The
compiled kernels (firmware/kernels) are timed beside their numpy references in the same run,
with the ratio reference/compiled.
"""

from __future__ import annotations

import math

import numpy as np

from firmware.dynamics import coriolis_matrix, mass_matrix
from firmware.kernels import kinematics as kk
from firmware.kernels import model as km
from firmware.kinematics import FkStatus, forward_kinematics, inverse_kinematics, jacobian
from firmware.model import continuous_model, discretize
from firmware.params import load_params
from firmware.rotation import rotation_matrix
from tools.benchmarks.timing import measure

NAME = "kinematics"
HELP = "IK, warm-started FK, Jacobian+M+C, continuous model + ZOH discretisation"

STEP_S = 0.5e-3


def _motions(neutral: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """(n,6) pose sequences sampled every 0.5 ms: a 0.15 rad 2 Hz pitch sine, 0.5 m/s along X."""
    t = np.arange(n) * STEP_S
    pitch = np.tile(neutral, (n, 1))
    pitch[:, 4] = 0.15 * np.sin(2.0 * math.pi * 2.0 * t)
    trans = np.tile(neutral, (n, 1))
    trans[:, 0] = -0.15 + (0.5 * t) % 0.30  # sweeps x through -0.15..0.15 m
    return {"pitch_sine_2hz": pitch, "x_translation_0p5mps": trans}


def _fk_case(geom, poses: np.ndarray, repeat: int) -> dict:
    lengths = np.array([inverse_kinematics(geom, q)[0] for q in poses])
    iters: list[int] = []
    k = [0]

    def solve() -> None:
        i = k[0] % (len(poses) - 1) + 1
        k[0] += 1
        res = forward_kinematics(geom, lengths[i], poses[i - 1])
        if res.status is not FkStatus.CONVERGED:
            raise RuntimeError(f"benchmark FK failed at sample {i}: {res.status}")
        iters.append(res.iterations)

    fig = measure(solve, repeat=repeat)
    fig["iter_mean"] = float(np.mean(iters))
    fig["iter_max"] = int(np.max(iters))
    return fig


def run(quick: bool = False) -> dict:
    repeat = 200 if quick else 2000
    params = load_params()
    g, plate = params.geometry, params.plate
    q = g.neutral_pose() + np.array([0.03, -0.02, 0.05, 0.05, -0.08, 0.04])
    nu = np.array([0.2, -0.1, 0.05, 0.5, -0.3, 0.2])
    out: dict[str, dict] = {}
    out["ik"] = measure(lambda: inverse_kinematics(g, q), repeat=repeat)
    for name, poses in _motions(g.neutral_pose(), 1000).items():
        out[f"fk_warm_{name}"] = _fk_case(g, poses, repeat)

    def jmc() -> None:
        R = rotation_matrix(q[3], q[4], q[5])
        jacobian(g, q)
        mass_matrix(plate, R)
        coriolis_matrix(plate, R, nu[3:])

    out["jacobian_mass_coriolis"] = measure(jmc, repeat=repeat)
    out["continuous_model"] = measure(lambda: continuous_model(g, plate, q, nu), repeat=repeat)
    model = continuous_model(g, plate, q, nu)
    for dt in (0.5e-3, 3e-3):
        out[f"discretize_{dt * 1e3:g}ms"] = measure(lambda dt=dt: discretize(model, dt),
                                                    repeat=repeat)
    out["model_and_discretize_3ms"] = measure(
        lambda: discretize(continuous_model(g, plate, q, nu), 3e-3), repeat=repeat
    )
    out.update(_compiled(g, plate, q, nu, repeat))
    return out


def _compiled(g, plate, q, nu, repeat: int) -> dict[str, dict]:
    """FK and the lag model's linearisation + hold on the kernels, with the reference ratio."""
    from firmware.model import with_actuator_lag

    base, plate_cols = np.array(g.base_cols), np.array(g.plate_cols)
    poses = _motions(g.neutral_pose(), 1000)["pitch_sine_2hz"]
    lengths = np.array([inverse_kinematics(g, p)[0] for p in poses])
    work, piv, guess = np.zeros((8, 6, 6)), np.zeros(6, dtype=np.int64), np.zeros(6)
    k = [0]

    def fk_kernel() -> None:
        i = k[0] % (len(poses) - 1) + 1
        k[0] += 1
        guess[:] = poses[i - 1]
        kk.forward_kinematics_into(base, plate_cols, lengths[i], guess, 1e-10, 30, 1e8, work,
                                   piv)

    def fk_ref() -> None:
        i = k[0] % (len(poses) - 1) + 1
        k[0] += 1
        forward_kinematics(g, lengths[i], poses[i - 1])

    J, Ti, W, K, gg = (np.zeros((6, 6)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((6, 6)),
                       np.zeros(6))
    Ad, Bd, cd = np.zeros((18, 18)), np.zeros((18, 6)), np.zeros(18)
    dwork, phi = np.zeros((12, 3, 6)), np.zeros(km.MAX_TERMS + 3)
    inertia, inertia_inv = np.array(plate.inertia), np.array(plate.inertia_inv)
    grav, w0 = np.array([0.0, 0.0, -9.81]), np.zeros(6)

    def model_kernel() -> None:
        km.linearise_into(base, plate_cols, plate.mass_kg, inertia, inertia_inv, q, nu, w0,
                          grav, J, Ti, W, K, gg, work)
        km.discretise_into(Ti, W, K, gg, 1.0 / 1.5e-3, 10.0, 3e-3, Ad, Bd, cd, dwork, phi)

    def model_ref() -> None:
        discretize(with_actuator_lag(continuous_model(g, plate, q, nu), 1.5e-3, 10.0), 3e-3)

    out: dict[str, dict] = {}
    for name, fk, ref in (("fk_warm_pitch_sine_2hz", fk_kernel, fk_ref),
                          ("lag_model_and_hold_3ms", model_kernel, model_ref)):
        c = measure(fk, repeat=repeat)
        r = measure(ref, repeat=max(repeat // 4, 50))
        c["reference_median_us"] = r["median_us"]
        c["reference_over_compiled"] = r["median_us"] / c["median_us"]
        out[f"{name} (compiled)"] = c
    return out
