"""firmware/leg_controller.py: the caller's X/Y force (IMU yaw damping) on top of the inner loop."""

import numpy as np
import pytest

from firmware.estimator import LegEstimate
from firmware.kinematics import jacobian
from firmware.leg_controller import LegController
from firmware.params import load_params
from firmware.references import NEUTRAL_POSE, Hold
from firmware.rotation import rotation_matrix


def _controller(outer: str) -> tuple[LegController, LegEstimate]:
    p = load_params()
    ctrl = LegController(p.geometry, p.plate, p.controllers, kind="mpc", outer=outer,
                         reference=Hold(), period_s=0.003, delay_s=0.0015)
    pose = np.array(NEUTRAL_POSE, dtype=float)
    pose[:2] = (0.001, -0.002)  # off the reference, so the MPC pushes in X and Y itself
    est = LegEstimate(pose=pose, strut_forces=np.full(6, -100.0), support_force=600.0,
                      valid=True)
    ctrl.activate(est, f_target=600.0)
    return ctrl, est


def _wrench(est: LegEstimate, u: np.ndarray) -> np.ndarray:
    q = est.pose
    return jacobian(load_params().geometry, q, rotation_matrix(q[3], q[4], q[5])) @ u


@pytest.mark.parametrize("outer", ["off", "adaptive"])
def test_xy_force_changes_only_the_plates_x_and_y_force(outer):
    ctrl, est = _controller(outer)
    base = _wrench(est, ctrl.step(est, 3_000_000))
    ctrl2, est2 = _controller(outer)
    ctrl2.f_xy[:] = (40.0, -60.0)
    pushed = _wrench(est2, ctrl2.step(est2, 3_000_000))
    assert pushed - base == pytest.approx([40.0, -60.0, 0.0, 0.0, 0.0, 0.0], abs=1e-6)
    ctrl2.activate(est2, f_target=600.0)
    assert np.all(ctrl2.f_xy == 0.0)


def test_xy_gain_scales_only_the_mpcs_x_and_y_plate_force():
    # --legs all: the MPC's lateral force of a force-tracking leg is scaled (the free body's
    # tilt adds to the plate's mobility); Z and the moments stay the MPC's / the force law's
    ctrl, est = _controller("adaptive")
    base = _wrench(est, ctrl.step(est, 3_000_000))
    assert np.abs(base[:2]).min() > 1.0  # the MPC really pushes in X and Y here
    ctrl2, est2 = _controller("adaptive")
    ctrl2.xy_gain[:] = (0.5, 0.25)
    scaled = _wrench(est2, ctrl2.step(est2, 3_000_000))
    assert scaled[:2] == pytest.approx(base[:2] * (0.5, 0.25), rel=1e-6, abs=1e-6)
    assert scaled[2:] == pytest.approx(base[2:], abs=1e-6)
    # a pose-holding leg's command is never scaled (its MPC keeps every axis)
    hold, est3 = _controller("off")
    ref = _wrench(est3, hold.step(est3, 3_000_000))
    hold2, est4 = _controller("off")
    hold2.xy_gain[:] = 0.5
    assert _wrench(est4, hold2.step(est4, 3_000_000)) == pytest.approx(ref, abs=1e-9)
