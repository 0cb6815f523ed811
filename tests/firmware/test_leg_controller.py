"""firmware/leg_controller.py: the body-level inputs of `step` (IMU yaw damping, attitude
correction) on top of the inner loop, and the compiled step against its numpy reference."""

import numpy as np
import pytest

from firmware.estimator import LegEstimate
from firmware.kinematics import jacobian
from firmware.leg_controller import LegController, LegInputs
from firmware.params import load_params
from firmware.references import NEUTRAL_POSE, Hold
from firmware.rotation import rotation_matrix


def _controller(outer: str, xy_gain: float = 1.0, compiled: bool = True
                ) -> tuple[LegController, LegEstimate]:
    p = load_params()
    ctrl = LegController(p.geometry, p.plate, p.controllers, kind="mpc", outer=outer,
                         reference=Hold(), period_s=0.003, delay_s=0.0015, xy_gain=xy_gain,
                         compiled=compiled)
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
    inputs = LegInputs(f_xy=np.array([40.0, -60.0]))
    pushed = _wrench(est2, ctrl2.step(est2, 3_000_000, inputs=inputs))
    assert pushed - base == pytest.approx([40.0, -60.0, 0.0, 0.0, 0.0, 0.0], abs=1e-6)
    assert ctrl2.last_inputs.f_xy.tolist() == [40.0, -60.0]  # what telemetry reports
    ctrl2.activate(est2, f_target=600.0)
    assert np.all(ctrl2.last_inputs.f_xy == 0.0)


def test_the_attitude_correction_is_an_input_of_step_added_to_the_target():
    # a force-tracking leg: +50 N of correction asks the Z force law for 50 N more support
    ctrl, est = _controller("adaptive")
    base = _wrench(est, ctrl.step(est, 3_000_000))
    ctrl2, est2 = _controller("adaptive")
    more = _wrench(est2, ctrl2.step(est2, 3_000_000, inputs=LegInputs(f_correction=50.0)))
    # (J u)_z = m g - F_d with F_d = F_r + k_z (z - z_ref): the 50 N, less the spring on the
    # impedance's Z offset, which moves with the larger target
    k_z = load_params().controllers.control.z_stiffness_n_per_m
    d_off = ctrl2.z_offset - ctrl.z_offset
    assert d_off != 0.0
    assert more[2] - base[2] == pytest.approx(-50.0 + k_z * d_off, abs=1e-6)
    assert more[:2] == pytest.approx(base[:2], abs=1e-6)


def test_xy_gain_scales_only_the_mpcs_x_and_y_plate_force():
    # --legs all: the MPC's lateral force of a force-tracking leg is scaled (the free body's
    # tilt adds to the plate's mobility); Z and the moments stay the MPC's / the force law's
    ctrl, est = _controller("adaptive")
    base = _wrench(est, ctrl.step(est, 3_000_000))
    assert np.abs(base[:2]).min() > 1.0  # the MPC really pushes in X and Y here
    ctrl2, est2 = _controller("adaptive", xy_gain=0.5)
    scaled = _wrench(est2, ctrl2.step(est2, 3_000_000))
    assert scaled[:2] == pytest.approx(base[:2] * 0.5, rel=1e-6, abs=1e-6)
    assert scaled[2:] == pytest.approx(base[2:], abs=1e-6)
    # a pose-holding leg's command is never scaled (its MPC keeps every axis)
    hold, est3 = _controller("off")
    ref = _wrench(est3, hold.step(est3, 3_000_000))
    hold2, est4 = _controller("off", xy_gain=0.5)
    assert _wrench(est4, hold2.step(est4, 3_000_000)) == pytest.approx(ref, abs=1e-9)


@pytest.mark.parametrize("outer", ["off", "adaptive"])
def test_the_compiled_step_matches_the_numpy_reference(outer):
    # the whole MPC path (linearise, both holds, x0 over the dead time, condense, piqp, the
    # wrench edits) on the kernels against the reference path, over a moving estimate
    rng = np.random.default_rng(7)
    a, est_a = _controller(outer, compiled=True)
    b, est_b = _controller(outer, compiled=False)
    for k in range(30):
        pose = np.array(NEUTRAL_POSE) + rng.normal(0, [2e-3] * 3 + [5e-3] * 3)
        twist = rng.normal(0, [0.02] * 3 + [0.1] * 3)
        wrench = rng.normal(0, [20.0, 20.0, 100.0, 5.0, 5.0, 5.0])
        for e in (est_a, est_b):
            e.pose, e.twist, e.wrench_ext = pose.copy(), twist.copy(), wrench.copy()
            e.strut_forces = rng.normal(-100, 0.0, 6)
        inputs = LegInputs(f_correction=float(k), f_xy=np.array([k * 1.0, -k * 2.0]))
        ua = a.step(est_a, (k + 1) * 3_000_000, inputs=inputs)
        ub = b.step(est_b, (k + 1) * 3_000_000, inputs=inputs)
        assert ua == pytest.approx(ub, abs=1e-6)  # N, of commands of ~100 N


def _overloaded(limit_n: float) -> tuple[LegController, LegEstimate]:
    """A force-tracking leg 300 N over its target, struts limited to `limit_n`."""
    p = load_params(overrides=[f"drives.rig.force_limit_n={limit_n}"])
    ctrl = LegController(p.geometry, p.plate, p.controllers, kind="mpc", outer="adaptive",
                         reference=Hold(), period_s=0.003, delay_s=0.0015)
    est = LegEstimate(pose=np.array(NEUTRAL_POSE, dtype=float), strut_forces=np.full(6, -100.0),
                      support_force=600.0, valid=True)
    ctrl.activate(est, f_target=600.0)
    est.support_force = 900.0
    return ctrl, est


def test_a_saturated_leg_holds_its_outer_loop():
    ctrl, est = _overloaded(50.0)  # the Z force law asks more than 50 N of some strut
    ctrl.step(est, 3_000_000)
    assert ctrl.saturated
    z1, gs1 = ctrl.z_offset, ctrl.gs.correction.copy()
    for k in range(2, 6):
        ctrl.step(est, k * 3_000_000)
    assert ctrl.z_offset == z1  # held while its struts are at the limit
    np.testing.assert_array_equal(ctrl.gs.correction, gs1)
    free, est2 = _overloaded(700.0)
    for k in range(1, 6):
        free.step(est2, k * 3_000_000)
    assert not free.saturated
    assert free.z_offset > z1 + 1e-5  # the same error moves an unsaturated leg's offset


def test_another_legs_saturation_holds_this_legs_outer_loop():
    ctrl, est = _overloaded(700.0)
    ctrl.step(est, 3_000_000)
    z1 = ctrl.z_offset
    inputs = LegInputs(others_saturated=True)
    for k in range(2, 6):
        ctrl.step(est, k * 3_000_000, inputs=inputs)
    assert not ctrl.saturated and ctrl.z_offset == z1
    inputs.others_saturated = False
    ctrl.step(est, 6 * 3_000_000, inputs=inputs)
    assert ctrl.z_offset > z1


def test_the_firmware_holds_the_force_tracking_legs_while_another_leg_saturates():
    from tests.firmware.rig import Rig
    from tests.firmware.test_app import QUIET_RULES

    # left legs adaptive, right legs hold pose; ACTIVE from tick 10, no strut near its limit
    # before tick ~40 (the struts' largest command: ~200 N at tick 20)
    rig = Rig(robot=True, overrides=QUIET_RULES)
    try:
        rig.run(16)
        assert not any(c.saturated for c in rig.fw.controllers)
        ctrls = rig.fw.controllers
        tracking = [c for c in ctrls if c.impedance is not None]
        assert len(tracking) == 2
        before = [(c.impedance.state.e, c.impedance.state.w) for c in tracking]
        rig.run(1)  # free: the standing robot's force errors move the offsets
        moved = [(c.impedance.state.e, c.impedance.state.w) for c in tracking]
        assert all(m != b for m, b in zip(moved, before, strict=True))
        ctrls[2].saturated = True  # a pose-holding leg at its force limit (its last step)
        rig.run(1)  # the force-tracking legs step before it in the cycle: they see it and hold
        held = [(c.impedance.state.e, c.impedance.state.w) for c in tracking]
        assert held == moved
    finally:
        rig.close()


def test_the_bodys_share_enters_the_prediction_on_a_free_base_only():
    # the robot's base moves with the body (firmware/model.py BaseBody), the rig's does not:
    # a lateral plate force (1 N) on the robot moves the plate in A by its own mass and the
    # body's (mostly its roll): 1 + s m_p (1/M + h^2 / I_xx) ~ 3.5 times the rig's answer
    p = load_params()
    est = LegEstimate(pose=np.array(NEUTRAL_POSE, dtype=float), strut_forces=np.full(6, -100.0),
                      support_force=600.0, valid=True)
    lateral = {}
    for free in (False, True):
        c = LegController(p.geometry, p.plate, p.controllers, kind="mpc", outer="off",
                          reference=Hold(), period_s=0.003, delay_s=0.0015, free_base=free)
        m, _, J = c._lin.update(est, np.zeros(6))
        f_y = np.linalg.solve(J, np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
        lateral[free] = float(m.Ad[7, 12:18] @ f_y)  # plate Y velocity after T, per N (lag model)
    mp = p.controllers.mpc
    h = NEUTRAL_POSE[2] + mp.body_base_z_m
    want = 1.0 + mp.body_share * p.plate.mass_kg * (1.0 / mp.body_mass_kg
                                                     + h**2 / mp.body_inertia_kgm2[0])
    assert lateral[True] / lateral[False] == pytest.approx(want, rel=1e-9)
    assert 3.0 < want < 4.0


@pytest.mark.parametrize("kind", ["strided", "float32"])
def test_the_step_converts_an_estimate_that_is_not_float64_every_cycle(kind):
    # the compiled step skips the float64 conversion for the estimate's own float64 arrays it
    # has seen; a vector that needs a copy (a strided view, another dtype) must be converted
    # again every cycle, its changing contents seen: bit for bit the float64 estimate's steps
    rng = np.random.default_rng(3)
    a, est_a = _controller("adaptive")
    b, est_b = _controller("adaptive")
    blocks = {f: np.zeros((6, 2)) for f in ("pose", "twist", "wrench_ext", "strut_forces")}
    stable = {f: np.zeros(6) for f in ("pose", "twist", "wrench_ext", "strut_forces")}
    for f, v in stable.items():
        setattr(est_a, f, v)
    for k in range(20):
        values = {"pose": np.array(NEUTRAL_POSE) + rng.normal(0, [2e-3] * 3 + [5e-3] * 3),
                  "twist": rng.normal(0, [0.02] * 3 + [0.1] * 3),
                  "wrench_ext": rng.normal(0, [20.0, 20.0, 100.0, 5.0, 5.0, 5.0]),
                  "strut_forces": rng.normal(-100, 5.0, 6)}
        for f, v in values.items():
            v = v.astype(np.float32).astype(np.float64)  # exact in float32 too
            stable[f][:] = v  # the same arrays every cycle, contents changed in place
            if kind == "strided":
                if k == 0:
                    setattr(est_b, f, blocks[f][:, 0])  # every other float of a (6, 2) block
                getattr(est_b, f)[:] = v
            else:
                if k == 0:
                    setattr(est_b, f, np.zeros(6, dtype=np.float32))
                getattr(est_b, f)[:] = v
        ua = a.step(est_a, (k + 1) * 3_000_000).copy()
        ub = b.step(est_b, (k + 1) * 3_000_000).copy()
        assert np.array_equal(ua, ub), k
    assert a._seen[0] is est_a.pose and b._seen[0] is not est_b.pose
