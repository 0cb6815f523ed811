"""The two plant configurations the firmware can be connected to, behind one interface.

- `make_robot(params, terrain, seed)`: the whole robot (body + 4 legs + wheels) on a terrain,
  starting
  at rest on flat ground in static equilibrium with every drive braked.
- `make_rig(params, seed)`: the paper's ADAMS set-up (Sec. 4): one leg, base fixed in the world with
  A's
  Z up, the plate hanging free at its neutral pose, no ground, no IMU, drives braked.

Both provide: n_legs, t_ns, substep_ns, imu_period_ns, advance_to, command_strut, sample_struts,
sample_imu, set_drive_speed, ground_truth, support_forces (docs/plant.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from plant import geometry
from plant.actuator import MODE_BRAKE, MODE_FORCE, ActuatorBank
from plant.contact import WheelContacts
from plant.errors import CommandError
from plant.ground_truth import GroundTruth, poses_into
from plant.params import RobotParams
from plant.rigid_body import Mechanism
from plant.sensors import Imu, StrutSensors
from plant.terrain import Terrain

LEG_SIDES = (0, 0, 1, 1)  # LF, LH on the left profile; RF, RH on the right (docs/conventions.md)
RIG_BASE_HEIGHT_M = 2.0  # height of the rig's base frame A in the world (no ground, so arbitrary)


class _Plant:
    """Shared machinery: time keeping, command checks, sensors, ground truth."""

    def __init__(
        self, params: RobotParams, mech: Mechanism, seed: int, leg_offsets: np.ndarray
    ) -> None:
        self.params = params
        self.mech = mech
        self.n_legs = mech.n_legs
        self.substep_ns = params.substep_ns
        self.imu_period_ns = params.sensors.imu_period_ns
        self.t_ns = 0
        self.listener: Callable[[GroundTruth], None] | None = None
        # the substeps between drive events in one compiled call (False: one `Mechanism.step`
        # per substep from Python, the loop it is tested against; a listener needs that too)
        self.compiled_loop = True
        ss_cells, ss_imu = np.random.SeedSequence(seed).spawn(2)
        self.strut_sensors = StrutSensors(
            params.sensors, params.substep_ns, np.random.default_rng(ss_cells), mech.lengths
        )
        self._imu_rng = np.random.default_rng(ss_imu)
        self._x0 = float(mech.pb[0])
        self._dt = params.substep_ns * 1e-9
        # origin of each leg's frame A in the body frame (the rig: A is the fixed base itself)
        self.leg_origins = np.ascontiguousarray(leg_offsets, dtype=float)

    @property
    def actuators(self) -> ActuatorBank:
        return self.mech.act

    def advance_to(self, t_ns: int) -> None:
        """Integrate fixed substeps up to t_ns (a multiple of substep_ns, not in the past)."""
        if t_ns % self.substep_ns:
            raise CommandError(
                f"advance_to({t_ns}): not a multiple of the substep {self.substep_ns} ns"
            )
        if t_ns < self.t_ns:
            raise CommandError(f"advance_to({t_ns}): the plant is already at {self.t_ns} ns")
        mech, dt, sub = self.mech, self._dt, self.substep_ns
        if self.listener is not None or not (mech.compiled and self.compiled_loop):
            while self.t_ns < t_ns:
                mech.step(self.t_ns, dt)
                self.t_ns += sub
                self.strut_sensors.push(mech.lengths)
                if self.listener is not None:
                    self.listener(self.ground_truth())
            return
        sensors = self.strut_sensors  # the compiled loop records their length history itself
        while self.t_ns < t_ns:
            n, sensors.head = mech.advance(self.t_ns, (t_ns - self.t_ns) // sub, sub,
                                           sensors.ring, sensors.head)
            self.t_ns += n * sub

    def command_strut(
        self, leg: int, strut: int, force_n: float, mode: int, t_apply_ns: int
    ) -> None:
        """Queue a drive command; it takes effect at the first substep starting at or after
        t_apply_ns.
        """
        if not 0 <= leg < self.n_legs:
            raise CommandError(f"command_strut: leg {leg} out of range 0..{self.n_legs - 1}")
        if not 0 <= strut < 6:
            raise CommandError(f"command_strut: strut {strut} out of range 0..5")
        if mode not in (MODE_BRAKE, MODE_FORCE):
            raise CommandError(
                f"command_strut: mode {mode} is neither MODE_BRAKE (0) nor MODE_FORCE (1)"
            )
        if not math.isfinite(force_n):
            raise CommandError(f"command_strut: force {force_n} is not finite")
        self.mech.act.command(leg, strut, force_n, mode, t_apply_ns)

    def sample_struts(self, leg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lengths m, velocities m/s, forces N) of `leg`'s six struts as the drives report them
        now.
        """
        if not 0 <= leg < self.n_legs:
            raise CommandError(f"sample_struts: leg {leg} out of range 0..{self.n_legs - 1}")
        return self.strut_sensors.sample(leg, self.mech.lengths[leg], self.mech.f_strut[leg])

    def support_forces(self) -> np.ndarray:
        """True vertical ground force on each wheel (N), (n_legs,)."""
        return self.mech.support.copy()

    def ground_truth(self) -> GroundTruth:
        m = self.mech
        body_pose, plate_poses = np.empty(6), np.empty((self.n_legs, 6))
        poses_into(m.P, m.R, self.leg_origins, body_pose, plate_poses)
        return GroundTruth(
            t_ns=int(self.t_ns),
            body_pose=body_pose,
            body_twist=np.concatenate([m.vb, m.wb]),
            body_accel_z=float(m.ab[2]),
            plate_poses=plate_poses,
            plate_twists=m.nu[:, :6].copy(),
            strut_lengths=m.lengths.copy(),
            strut_forces=m.f_strut.copy(),
            drive_modes=m.act.mode.astype(np.int64),
            contact_normal_n=m.fn.copy(),
            contact_tangential_n=m.ft.copy(),
            support_n=m.support.copy(),
            wheel_x_m=m.wheel_x.copy(),
            distance_m=float(m.pb[0] - self._x0),
        )


class Robot(_Plant):
    """The whole robot on a terrain."""

    def __init__(self, params: RobotParams, terrain: Terrain, seed: int) -> None:
        self.terrain = terrain
        self._offsets = params.body.leg_offsets()
        mech = _standing_robot(params, terrain, self._offsets)
        super().__init__(params, mech, seed, self._offsets)
        self.imu = Imu(params.sensors, self._imu_rng)

    def sample_imu(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(gyro rad/s, accel m/s^2) in the body frame, with noise and bias."""
        m = self.mech
        return self.imu.sample_world(m.Rb, m.wb, m.ab, m.g_vec)

    def set_drive_speed(self, v_mps: float) -> None:
        """Wheel motors' speed setpoint, as a ground speed (m/s) at the wheel radius.

        The drives ramp their setpoint at `wheel.speed_ramp_mps2`, as wheel drives do.
        """
        self.mech.omega_target = float(v_mps) / self.params.wheel.radius_m


class Rig(_Plant):
    """One leg, base fixed in the world (A = world axes), plate hanging free."""

    def __init__(self, params: RobotParams, seed: int) -> None:
        mech = _hanging_rig(params)
        super().__init__(params, mech, seed, np.zeros((1, 3)))

    def sample_imu(self) -> None:
        return None

    def set_drive_speed(self, v_mps: float) -> None:
        """No wheel drive on the rig: ignored."""



def make_robot(params: RobotParams, terrain: Terrain, seed: int) -> Robot:
    """The whole robot at rest on `terrain` at x = 0, in static equilibrium, drives braked."""
    return Robot(params, terrain, seed)


def make_rig(params: RobotParams, seed: int) -> Rig:
    """The single-leg rig of the paper's Sec. 4, plate at neutral in equilibrium on its braked
    struts.
    """
    return Rig(params, seed)


# -- initial states --------------------------------------------------------------------------------
def _plate_strut_forces(params: RobotParams, p_ab: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Strut forces f (6,) with J_p f = wrench (paper Eq. 10), plate at p_ab in A, level."""
    geo = params.geometry
    return np.linalg.solve(geometry.jacobian(geo.a, geo.b, p_ab, np.eye(3)), wrench)


def _brake_holds(params: RobotParams, lengths: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Hold lengths so that the braked struts transmit f at `lengths` (brake spring pre-settled)."""
    act = params.actuator
    return lengths + (f + act.pretension_n) / act.brake_stiffness


def _standing_robot(params: RobotParams, terrain: Terrain, offsets: np.ndarray) -> Mechanism:
    g = params.gravity_mps2
    m_p = params.plate_mass_kg
    # Body statics: each leg carries (F_i - m_p g) up the vertical through its B; the 3 equations
    # (sum Fz, Mx, My) for 4 legs are solved least-norm = the equal-stiffness (planar) distribution.
    eq = np.vstack([np.ones(4), offsets[:, 1], offsets[:, 0]])
    share = np.linalg.lstsq(eq, np.array([params.body.mass_kg * g, 0.0, 0.0]), rcond=None)[0]
    wheel_load = share + m_p * g
    geo, wh = params.geometry, params.wheel
    ground = np.array([float(terrain.height(offsets[i, 0], LEG_SIDES[i])) for i in range(4)])
    plate_z = ground + wh.radius_m - wheel_load / params.contact.tire_stiffness + wh.axle_offset_m
    body_z = float(np.mean(plate_z)) + geo.neutral_height_m - params.body.base_frame_z_m

    contacts = WheelContacts(terrain, LEG_SIDES, wh.radius_m)
    holds = np.zeros((4, 6))
    placeholder = ActuatorBank(4, params.actuator, params.strut, holds)
    mech = Mechanism(params, offsets, placeholder, contacts, fixed_base=False)
    mech.P[4] = (0.0, 0.0, body_z)
    mech.P[:4] = offsets
    mech.P[:4, 2] = plate_z
    mech.kinematics()
    f0 = np.zeros((4, 6))
    for i in range(4):
        p_ab = mech.pp[i] - (mech.pb + offsets[i])
        f0[i] = _plate_strut_forces(params, p_ab, np.array([0.0, 0.0, -share[i], 0.0, 0.0, 0.0]))
    mech.act = ActuatorBank(
        4, params.actuator, params.strut, _brake_holds(params, mech.lengths, f0)
    )
    mech.f_strut = f0
    mech.fn = wheel_load.copy()
    mech.support = wheel_load.copy()
    mech.wheel_x = mech.pp[:, 0].copy()
    return mech


def _hanging_rig(params: RobotParams) -> Mechanism:
    geo = params.geometry
    holds = np.zeros((1, 6))
    mech = Mechanism(
        params, np.zeros((1, 3)), ActuatorBank(1, params.actuator, params.strut, holds), None, True
    )
    p_ab = np.array([0.0, 0.0, -geo.neutral_height_m])
    mech.P[1] = (0.0, 0.0, RIG_BASE_HEIGHT_M)
    mech.P[0] = mech.P[1] + p_ab
    mech.kinematics()
    f0 = _plate_strut_forces(
        params, p_ab, np.array([0.0, 0.0, params.plate_mass_kg * params.gravity_mps2, 0, 0, 0])
    )
    mech.act = ActuatorBank(
        1, params.actuator, params.strut, _brake_holds(params, mech.lengths, f0[None])
    )
    mech.f_strut = f0[None].copy()
    return mech
