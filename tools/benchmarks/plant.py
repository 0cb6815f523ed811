"""Plant benchmarks: cost of one substep (whole robot, rig) and the plant's real-time factor.

Cases (all with the packaged plant/robot.toml, 250 us substeps, drives braked):
- `robot_substep_flat`: one whole-robot substep, rolling at 0.5 m/s on flat ground.
- `robot_substep_bump`: one whole-robot substep with the left wheels on bump 1.
- `rig_substep`: one single-leg rig substep (no contact).
  Each of the three is timed compiled (plant/kernels.py) and on the numpy reference
  (`Mechanism.step_reference`, `*_reference`) in the same run; `reference_ratio` = reference /
  compiled median.
- `robot_tick`, `rig_tick`: one 3 ms control cycle of the plant (12 substeps, a command to every
  drive each cycle as the firmware sends them): the compiled substep loop (`substeps`, one call
  between drive events) against one `Mechanism.step` call per substep (`*_per_substep`),
  interleaved in the same run; `ratio` = per-substep / loop median.
- `ground_truth_poses`: the snapshot's poses compiled (`poses_into`) against the numpy reference
  (`poses_reference`), interleaved; `ground_truth` the whole snapshot.
- `rtf_flat`, `rtf_speed_bumps`: the plant alone advanced in 3 ms cycles at 0.5 m/s; figures per
  cycle, `rtf` = simulated time / wall time (speed-bumps covers both bumps: 25 s, quick 8 s).
"""

from __future__ import annotations

import time

import numpy as np

from plant.actuator import MODE_FORCE
from plant.ground_truth import poses_into, poses_reference
from plant.params import load_robot
from plant.robot import make_rig, make_robot
from plant.terrain import load_terrain
from tools.benchmarks.timing import measure, measure_ab, summarize_ns

NAME = "plant"
HELP = "plant substep cost (robot, rig) and real-time factor on flat ground and the speed bumps"
CYCLE_NS = 3_000_000


def _rolling(terrain: str):
    robot = make_robot(load_robot(), load_terrain(terrain), seed=0)
    robot.set_drive_speed(0.5)
    return robot


def _substep(plant) -> dict[str, float]:
    dt = plant.substep_ns
    return measure(lambda: plant.advance_to(plant.t_ns + dt), repeat=2000, warmup=100)


def _both(out: dict[str, dict], name: str, plant) -> None:
    """Time `plant`'s substep compiled, then on the numpy reference from the same state."""
    out[name] = _substep(plant)
    plant.mech.compiled = False
    out[f"{name}_reference"] = _substep(plant)
    plant.mech.compiled = True
    out[name]["reference_ratio"] = out[f"{name}_reference"]["median_us"] / out[name]["median_us"]


def _ticker(plant, latency_ns: int):
    """One control cycle of `plant`: every drive commanded (its force now) `latency_ns` into the
    cycle, as the drives apply the firmware's RPDOs, then advanced to the cycle's end."""

    def tick() -> None:
        t = plant.t_ns
        f = plant.mech.f_strut
        for leg in range(plant.n_legs):
            for strut in range(6):
                plant.command_strut(leg, strut, float(f[leg, strut]), MODE_FORCE, t + latency_ns)
        plant.advance_to(t + CYCLE_NS)

    return tick


def _ticks(out: dict[str, dict], name: str, make) -> None:
    """The compiled loop against one step per substep, each on its own plant from one state."""
    loop, per_substep = make(), make()
    per_substep.compiled_loop = False
    out[name], out[f"{name}_per_substep"] = measure_ab(
        _ticker(loop, 400_000), _ticker(per_substep, 400_000), repeat=400, blocks=8
    )


def _poses(out: dict[str, dict], robot) -> None:
    m = robot.mech
    off = robot.leg_origins
    body, plates = np.empty(6), np.empty((robot.n_legs, 6))
    out["ground_truth_poses"], out["ground_truth_poses_reference"] = measure_ab(
        lambda: poses_into(m.P, m.R, off, body, plates), lambda: poses_reference(m.P, m.R, off)
    )
    out["ground_truth"] = measure(robot.ground_truth, repeat=2000)


def _rtf(terrain: str, seconds: float) -> dict[str, float]:
    robot = _rolling(terrain)
    n = round(seconds * 1e9 / CYCLE_NS)
    samples = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = time.perf_counter_ns()
        robot.advance_to((i + 1) * CYCLE_NS)
        samples[i] = time.perf_counter_ns() - t0
    fig = summarize_ns(samples)
    fig["rtf"] = n * CYCLE_NS / float(samples.sum())
    fig["distance_m"] = robot.ground_truth().distance_m
    return fig


def _on_bump():
    """A robot rolled forward until its left-front wheel is on bump 1's rising flank (x ~ 2.6 m)."""
    robot = _rolling("speed-bumps")
    t = 0
    while robot.ground_truth().wheel_x_m[0] < 2.6:
        t += CYCLE_NS
        robot.advance_to(t)
    return robot


def run(quick: bool) -> dict[str, dict]:
    out: dict[str, dict] = {}
    robot = _rolling("flat")
    robot.advance_to(300 * CYCLE_NS)  # up to speed
    _both(out, "robot_substep_flat", robot)
    _both(out, "robot_substep_bump", _on_bump())
    _both(out, "rig_substep", make_rig(load_robot(), seed=0))
    _ticks(out, "robot_tick", lambda: _rolling("flat"))
    _ticks(out, "rig_tick", lambda: make_rig(load_robot(), seed=0))
    _poses(out, robot)
    out["rtf_flat"] = _rtf("flat", 2.0 if quick else 10.0)
    out["rtf_speed_bumps"] = _rtf("speed-bumps", 8.0 if quick else 25.0)
    return out
