"""The firmware's own decisions (firmware/app.py), on fake buses with no plant (app_harness.py).

One test per supervisor rule and per control law that app.py has: forward-kinematics failure ->
FAULT after `supervisor.fk_fault_cycles`, MPC fallback -> FAULT after
`supervisor.fallback_fault_cycles`, a stale sensor cycle repeats the last command, and the Z-force
law of a force-tracking leg. Each rule is checked at two parameter values, so a hard-coded count
fails too.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware.kinematics import jacobian
from firmware.modes import Mode
from firmware.rotation import rotation_matrix
from tests.firmware.app_harness import PROTOCOL, Harness

BRAKE, FORCE = 0, 1
UNREACHABLE = [0.35, 1.9, 0.35, 1.9, 0.35, 1.9]  # m: no plate pose has these strut lengths
NO_LENGTH_RATE = "plausibility.strut_length=1e9"  # m/s
# the fake leg moves its lengths without a matching velocity signal (and the reverse): the
# plausibility rules (firmware/supervisor.py) are lifted where a test is about something else
NO_CONSISTENCY = "supervision.consistency_tol_m=1.0"
NO_STUCK = "supervision.stuck_arm_quanta=1e9"


@pytest.mark.parametrize("n", [3, 5])
def test_fk_failure_faults_after_fk_fault_cycles(n):
    # the jump to unreachable lengths would also be refused by the HAL's rate plausibility
    # (hal.toml [plausibility]); lifted here so the FK rule alone is what is tested
    h = Harness([f"supervisor.fk_fault_cycles={n}", NO_CONSISTENCY], hal_overrides=[NO_LENGTH_RATE])
    h.run_until_active()
    h.tick()
    h.leg.lengths[:] = UNREACHABLE
    for _ in range(n - 1):
        modes, _f = h.tick()
        assert h.fw.mode is Mode.ACTIVE and (modes == FORCE).all()
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT
    assert (modes == BRAKE).all()
    h.tick()
    assert h.fw.mode is Mode.SAFE


def test_fk_recovering_before_the_limit_does_not_fault():
    h = Harness(["supervisor.fk_fault_cycles=3", NO_CONSISTENCY], hal_overrides=[NO_LENGTH_RATE])
    h.run_until_active()
    good = h.leg.lengths.copy()
    for _ in range(4):  # two failures, one good solve, two failures: never 3 in a row
        for lengths in (UNREACHABLE, UNREACHABLE, good):
            h.leg.lengths[:] = lengths
            h.tick()
    assert h.fw.mode is Mode.ACTIVE


@pytest.mark.parametrize("n", [4, 7])
def test_mpc_fallback_faults_after_fallback_fault_cycles(n):
    # one piqp iteration never converges: every solve falls back
    h = Harness(["mpc.max_iter=1", f"supervisor.fallback_fault_cycles={n}"])
    h.run_until_active()  # the activation cycle's control task is fallback 1
    for _ in range(n - 1):
        h.tick()
        assert h.fw.mode is Mode.ACTIVE
    modes, _f = h.tick()
    assert h.fw.mode is Mode.FAULT and (modes == BRAKE).all()


def test_converging_mpc_does_not_fault():
    h = Harness(["supervisor.fallback_fault_cycles=2"])
    h.run_until_active()
    for _ in range(10):
        h.tick()
    assert h.fw.mode is Mode.ACTIVE


def _moving(h: Harness, k: int) -> None:
    """A slow Z ramp of the measured pose: the controller's output changes every cycle."""
    p = h.pose.copy()
    p[2] += 1e-4 * k
    h.set_pose(p)


@pytest.mark.parametrize("fault", [
    "lost",
    "bad_crc",
])
def test_a_stale_sensor_cycle_repeats_the_last_command(fault):
    h = Harness()
    h.run_until_active()
    prev = None
    for k in range(4):
        _moving(h, k)
        _m, f = h.tick()
        if prev is not None:
            assert not np.array_equal(f, prev)  # control ran: the command moved
        prev = f
    _moving(h, 4)
    (h.leg.skip if fault == "lost" else h.leg.bad_crc).add(2)
    modes, stale = h.tick()
    assert (modes == FORCE).all() and h.fw.mode is Mode.ACTIVE
    np.testing.assert_array_equal(stale, prev)  # the previous command, bit for bit
    # the next frame's counter skips the lost/rejected one (E2E max_counter_delta = 1): rejected
    # too, so one more repeated cycle; then control resumes
    _moving(h, 5)
    _m, again = h.tick()
    np.testing.assert_array_equal(again, prev)
    _moving(h, 6)
    _m, after = h.tick()
    assert not np.array_equal(after, stale)
    assert h.fw.mode is Mode.ACTIVE


def _z_force(dz: float = 0.0, v: float = 0.0, overrides=(), first: bool = False) -> float:
    """(J_p u)_z of the first command after the measured plate moved by dz (m) at Z rate v
    (`first`: of the activation cycle's command, before any command of the law fed back)."""
    h = Harness([*overrides, NO_STUCK, NO_CONSISTENCY], outer="constant")
    J = jacobian(h.params.geometry, h.pose, rotation_matrix(*h.pose[3:]))
    nu = np.zeros(6)
    nu[2] = v
    # strut rates of that plate twist (Eq. 10: L_dot = J_p^T nu), from boot on: a constant twist
    # leaves the external-wrench estimate, hence the outer loop, undisturbed
    h.leg.velocities[:] = J.T @ nu
    modes, f = h.run_until_active()
    if first:
        return float(J[2] @ f)
    p = h.pose.copy()
    p[2] += dz
    h.set_pose(p)
    J = jacobian(h.params.geometry, p, rotation_matrix(*p[3:]))
    modes, f = h.tick()
    assert (modes == FORCE).all()
    return float(J[2] @ f)


@pytest.mark.parametrize("k_z", [6000.0, 2500.0])
def test_z_force_law_stiffness(k_z):
    # (J_p u)_z = m_p g - F_d,  F_d = F_r + k_z (z - z_ref) + b_z (z_dot - e_dot)
    over = [f"control.z_stiffness_n_per_m={k_z}"]
    d = 0.004  # 2 x 10 N at 2500 N/m: well above the load cells' DBC quanta (six struts)
    slope = (_z_force(+d, overrides=over) - _z_force(-d, overrides=over)) / (2 * d)
    assert slope == pytest.approx(-k_z, rel=0.03)


def test_z_force_law_damping():
    v = 0.04  # b v = 16 N: well above the commands' DBC quanta (six struts, two runs)
    b = 400.0
    with_b = _z_force(v=v, overrides=[f"control.z_damping_n_s_per_m={b}"], first=True)
    without = _z_force(v=v, overrides=["control.z_damping_n_s_per_m=0.0"], first=True)
    # 5 %: the strut rates travel quantised (0.2 mm/s) and the outer loop's e_dot is not exactly 0;
    # plus the wire's rounding: six commands to q/2 in each run, each strut's |z| share <= 1
    q = PROTOCOL.node_message(PROTOCOL.cylinders[0], "RPDO").spec.signal("force_cmd").scale
    assert abs((with_b - without) + b * v) <= 0.05 * b * v + 2 * 6 * q / 2


def test_a_pose_holding_leg_has_no_z_force_law():
    # outer "off": the MPC tracks Z itself; the stiffness parameter must not matter
    def fz(k):
        h = Harness([f"control.z_stiffness_n_per_m={k}", NO_CONSISTENCY])
        h.run_until_active()
        p = h.pose.copy()
        p[2] += 0.002
        h.set_pose(p)
        J = jacobian(h.params.geometry, p, rotation_matrix(*p[3:]))
        return float(J[2] @ h.tick()[1])

    assert fz(6000.0) == fz(1000.0)
