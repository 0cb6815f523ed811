"""Load (or, on a fresh installation, compile) the plant's kernels before the first tick.

The plant's kernels (the substep loop `plant/kernels.py`, the drives' command kernel, the poses
of `plant/ground_truth.py`, the sensors of `plant/sensors.py`, the CAN devices' command checks
of `plant/devices.py`) compile at their first call for the types they see; `warm_up` makes
those calls on the packaged whole robot standing on flat ground: a drive command, a few
substeps, one ground-truth snapshot (its sensors dispatch their kernels when built), and the
devices' own warm-up. The rig passes the same types, so it needs no warm-up of its own.
"""

from __future__ import annotations

from hal.jit import registries_without_scipy
from plant import devices
from plant.actuator import MODE_BRAKE
from plant.params import load_robot
from plant.robot import make_robot
from plant.terrain import flat

_done = False


def warm_up() -> None:
    """Dispatch every plant kernel once (once a process)."""
    global _done
    if _done:
        return
    with registries_without_scipy():
        robot = make_robot(load_robot(), flat(), 0)
        robot.command_strut(0, 0, 0.0, MODE_BRAKE, robot.substep_ns)
        robot.advance_to(4 * robot.substep_ns)
        robot.ground_truth()
        devices.warm_up()
    _done = True
