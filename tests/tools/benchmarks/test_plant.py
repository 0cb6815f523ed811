"""tools/benchmarks/plant.py: the tick case commands every drive and times both loops alike."""

from __future__ import annotations

from plant.actuator import MODE_FORCE
from plant.params import load_robot
from plant.robot import make_rig
from tools.benchmarks.plant import CYCLE_NS, _poses, _rolling, _ticker, _ticks


def test_ticker_commands_every_drive_and_advances_one_cycle():
    rig = make_rig(load_robot(), seed=0)
    tick = _ticker(rig, 400_000)
    tick()
    tick()
    assert rig.t_ns == 2 * CYCLE_NS
    assert (rig.actuators.mode == MODE_FORCE).all()  # every strut took its command


def test_tick_and_pose_cases_report_the_reference_ratio():
    out: dict[str, dict] = {}
    _ticks(out, "rig_tick", lambda: make_rig(load_robot(), seed=0))
    _poses(out, _rolling("flat"))
    for name in ("rig_tick", "ground_truth_poses"):
        ref = out[f"{name}_per_substep" if name.endswith("tick") else f"{name}_reference"]
        assert ref["n"] > 0 and out[name]["n"] == ref["n"]
        assert ref["ratio"] == ref["median_us"] / out[name]["median_us"]
