"""The true robot's parameters, read from plant/robot.toml through `hal.config.Table`.

Each section becomes a frozen dataclass in SI units (mm and degrees are converted here). Besides the
per-key checks of `Table`, the file is refused (one line naming the key) when the inertia is not
positive definite, the leg geometry is singular at its neutral pose, the stroke does not allow
+/-0.12 m of Z travel from neutral, or the substep is too coarse for the stiffest element (the
semi-implicit Euler integrator is stable for omega*dt < 2; we demand < 1.6, see docs/plant.md).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hal.config import ParamRecord, Table, apply_overrides, load_toml
from plant import geometry

DEFAULT_PATH = Path(__file__).with_name("robot.toml")
Z_TRAVEL_M = 0.12  # the stroke must allow this much Z travel either side of neutral
MAX_OMEGA_DT = 1.6  # stability margin of the explicit stiffness terms (limit is 2)


@dataclass(frozen=True)
class LegGeometry:
    """Joint points a (6,3) in A and b (6,3) in B, neutral height (m)."""

    a: np.ndarray
    b: np.ndarray
    neutral_height_m: float


@dataclass(frozen=True)
class BodyParams:
    total_mass_kg: float
    mass_kg: float  # body alone = total - 4 plates
    gyration_radii_m: np.ndarray  # (3,) about the body CoM, body axes
    wheelbase_m: float
    track_m: float
    com_forward_m: float
    com_lateral_m: float
    base_frame_z_m: float

    @property
    def inertia_kgm2(self) -> np.ndarray:
        """(3,) diagonal about the body CoM: mass_kg k^2, so a mass change keeps the shape."""
        return self.mass_kg * self.gyration_radii_m**2

    def leg_offsets(self) -> np.ndarray:
        """Origins of the leg base frames A in the body frame R, (4, 3) m, order LF, LH, RF, RH."""
        xf = 0.5 * self.wheelbase_m - self.com_forward_m
        xh = -0.5 * self.wheelbase_m - self.com_forward_m
        yl = 0.5 * self.track_m - self.com_lateral_m
        yr = -0.5 * self.track_m - self.com_lateral_m
        z = self.base_frame_z_m
        return np.array([[xf, yl, z], [xh, yl, z], [xf, yr, z], [xh, yr, z]])


@dataclass(frozen=True)
class WheelParams:
    radius_m: float
    axle_offset_m: float
    inertia_kgm2: float
    reduction_ratio: float
    motor_torque_limit_nm: float
    speed_gain_nm_s_per_rad: float
    speed_integral_gain_nm_per_rad: float
    speed_ramp_mps2: float

    @property
    def wheel_torque_limit_nm(self) -> float:
        return self.motor_torque_limit_nm * self.reduction_ratio


@dataclass(frozen=True)
class StrutParams:
    min_length_m: float
    max_length_m: float
    endstop_stiffness: float  # N/m
    endstop_damping: float  # N s/m


@dataclass(frozen=True)
class ActuatorParams:
    current_loop_tau_s: float
    force_limit_n: float
    static_friction_coeff: float
    dynamic_friction_coeff: float
    friction_floor_n: float
    stribeck_velocity_mps: float
    friction_reg_velocity_mps: float
    pretension_n: float
    silence_timeout_ns: int
    brake_stiffness: float  # N/m
    brake_damping: float  # N s/m


@dataclass(frozen=True)
class ContactParams:
    tire_stiffness: float  # N/m
    tire_damping: float  # N s/m
    friction_coeff: float
    rolling_resistance_coeff: float
    rolling_reg_velocity_mps: float
    longitudinal_stiffness: float  # N/m, carcass (plant/tyre.py)
    lateral_stiffness: float  # N/m
    longitudinal_damping: float  # N s/m
    lateral_damping: float  # N s/m
    longitudinal_relaxation_m: float
    lateral_relaxation_m: float


@dataclass(frozen=True)
class SensorParams:
    encoder_resolution_m: float
    velocity_window_s: float
    load_cell_noise_n: float
    load_cell_bias_n: float
    gyro_noise_density: float  # rad/s/sqrt(Hz)
    gyro_bias_radps: float
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_bias_mps2: float
    imu_rate_hz: int

    @property
    def imu_period_ns(self) -> int:
        return 1_000_000_000 // self.imu_rate_hz


@dataclass(frozen=True)
class RobotParams:
    """Everything the plant knows about the true robot, SI units."""

    geometry: LegGeometry
    plate_mass_kg: float
    plate_inertia_kgm2: np.ndarray  # (3,) diagonal about B
    body: BodyParams
    wheel: WheelParams
    strut: StrutParams
    actuator: ActuatorParams
    contact: ContactParams
    sensors: SensorParams
    substep_ns: int
    gravity_mps2: float
    source: str
    records: tuple[ParamRecord, ...]


def load_robot(path: str | Path | None = None, overrides: Iterable[str] = ()) -> RobotParams:
    """Read and validate the true robot (`path` None = the packaged plant/robot.toml).

    `overrides` are `KEY=VALUE` strings applied before validation (hal.config.apply_overrides).
    Raises hal.errors.ConfigError with one line naming file and key.
    """
    p = Path(path) if path is not None else DEFAULT_PATH
    source = p.name
    doc = apply_overrides(load_toml(p), overrides, source)
    root = Table(doc, source)

    g = root.table("geometry")
    base_d = g.float("base_joint_circle_diameter_mm", "mm", positive=True) * 1e-3
    plate_d = g.float("plate_joint_circle_diameter_mm", "mm", positive=True) * 1e-3
    height = g.float("neutral_height_mm", "mm", positive=True) * 1e-3
    base_ang = np.radians(g.floats("base_joint_angles_deg", "deg", length=6))
    plate_ang = np.radians(g.floats("plate_joint_angles_deg", "deg", length=6))
    g.done()
    geo = LegGeometry(
        geometry.joint_points(base_d, base_ang), geometry.joint_points(plate_d, plate_ang), height
    )
    p0, r0 = np.array([0.0, 0.0, -height]), np.eye(3)
    if np.linalg.cond(geometry.jacobian(geo.a, geo.b, p0, r0)) > 1e4:
        raise g.error(
            "plate_joint_angles_deg", "with the base joint angles makes the leg singular at neutral"
        )

    pl = root.table("plate")
    plate_mass = pl.float("mass_kg", "kg", positive=True)
    plate_inertia = np.array(pl.floats("inertia_kgm2", "kg m^2", length=3, positive=True))
    pl.done()
    _check_inertia(pl, plate_inertia)

    bt = root.table("body")
    total = bt.float("total_mass_kg", "kg", positive=True)
    if total <= 4 * plate_mass:
        raise bt.error(
            "total_mass_kg", f"must exceed the four plates' {4 * plate_mass:.3f} kg (got {total})"
        )
    body = BodyParams(
        total_mass_kg=total,
        mass_kg=total - 4 * plate_mass,
        gyration_radii_m=np.array(bt.floats("gyration_radii_m", "m", length=3, positive=True)),
        wheelbase_m=bt.float("wheelbase_m", "m", positive=True),
        track_m=bt.float("track_m", "m", positive=True),
        com_forward_m=bt.float("com_forward_m", "m"),
        com_lateral_m=bt.float("com_lateral_m", "m"),
        base_frame_z_m=bt.float("base_frame_z_m", "m"),
    )
    bt.done()
    _check_inertia(bt, body.gyration_radii_m**2, "gyration_radii_m")
    if abs(body.com_forward_m) >= 0.5 * body.wheelbase_m:
        raise bt.error("com_forward_m", "puts the CoM outside the wheelbase")
    if abs(body.com_lateral_m) >= 0.5 * body.track_m:
        raise bt.error("com_lateral_m", "puts the CoM outside the track")

    w = root.table("wheel")
    wheel = WheelParams(
        radius_m=0.5e-3 * w.float("diameter_mm", "mm", positive=True),
        axle_offset_m=1e-3 * w.float("axle_offset_mm", "mm", nonneg=True),
        inertia_kgm2=w.float("inertia_kgm2", "kg m^2", positive=True),
        reduction_ratio=w.float("reduction_ratio", "-", positive=True),
        motor_torque_limit_nm=w.float("motor_torque_limit_nm", "N m", nonneg=True),
        speed_gain_nm_s_per_rad=w.float("speed_gain_nm_s_per_rad", "N m s/rad", nonneg=True),
        speed_integral_gain_nm_per_rad=w.float("speed_integral_gain_nm_per_rad", "N m/rad",
                                               nonneg=True),
        speed_ramp_mps2=w.float("speed_ramp_mps2", "m/s^2", positive=True),
    )
    w.done()

    st = root.table("strut")
    strut = StrutParams(
        min_length_m=st.float("min_length_m", "m", positive=True),
        max_length_m=st.float("max_length_m", "m", positive=True),
        endstop_stiffness=st.float("endstop_stiffness_n_per_m", "N/m", positive=True),
        endstop_damping=st.float("endstop_damping_n_s_per_m", "N s/m", nonneg=True),
    )
    st.done()
    _check_stroke(st, geo, strut)

    ac = root.table("actuator")
    act = ActuatorParams(
        current_loop_tau_s=ac.float("current_loop_tau_s", "s", nonneg=True),
        force_limit_n=ac.float("force_limit_n", "N", positive=True),
        static_friction_coeff=ac.float("static_friction_coeff", "-", nonneg=True, max=1.0),
        dynamic_friction_coeff=ac.float("dynamic_friction_coeff", "-", nonneg=True, max=1.0),
        friction_floor_n=ac.float("friction_floor_n", "N", nonneg=True),
        stribeck_velocity_mps=ac.float("stribeck_velocity_mps", "m/s", positive=True),
        friction_reg_velocity_mps=ac.float("friction_reg_velocity_mps", "m/s", positive=True),
        pretension_n=ac.float("pretension_n", "N", nonneg=True),
        silence_timeout_ns=round(ac.float("silence_timeout_s", "s", positive=True) * 1e9),
        brake_stiffness=ac.float("brake_stiffness_n_per_m", "N/m", positive=True),
        brake_damping=ac.float("brake_damping_n_s_per_m", "N s/m", nonneg=True),
    )
    ac.done()
    if act.dynamic_friction_coeff > act.static_friction_coeff:
        raise ac.error("dynamic_friction_coeff", "must not exceed static_friction_coeff")

    ct = root.table("contact")
    contact = ContactParams(
        tire_stiffness=ct.float("tire_stiffness_n_per_m", "N/m", positive=True),
        tire_damping=ct.float("tire_damping_n_s_per_m", "N s/m", nonneg=True),
        friction_coeff=ct.float("friction_coeff", "-", nonneg=True),
        rolling_resistance_coeff=ct.float("rolling_resistance_coeff", "-", nonneg=True),
        rolling_reg_velocity_mps=ct.float("rolling_reg_velocity_mps", "m/s", positive=True),
        longitudinal_stiffness=ct.float("longitudinal_stiffness_n_per_m", "N/m", positive=True),
        lateral_stiffness=ct.float("lateral_stiffness_n_per_m", "N/m", positive=True),
        longitudinal_damping=ct.float("longitudinal_damping_n_s_per_m", "N s/m", nonneg=True),
        lateral_damping=ct.float("lateral_damping_n_s_per_m", "N s/m", nonneg=True),
        longitudinal_relaxation_m=ct.float("longitudinal_relaxation_length_m", "m", positive=True),
        lateral_relaxation_m=ct.float("lateral_relaxation_length_m", "m", positive=True),
    )
    ct.done()

    se = root.table("sensors")
    sensors = SensorParams(
        encoder_resolution_m=se.float("encoder_resolution_m", "m", positive=True),
        velocity_window_s=se.float("velocity_window_s", "s", positive=True),
        load_cell_noise_n=se.float("load_cell_noise_n", "N", nonneg=True),
        load_cell_bias_n=se.float("load_cell_bias_n", "N", nonneg=True),
        gyro_noise_density=se.float(
            "gyro_noise_density_radps_per_rthz", "rad/s/sqrt(Hz)", nonneg=True
        ),
        gyro_bias_radps=se.float("gyro_bias_radps", "rad/s", nonneg=True),
        accel_noise_density=se.float(
            "accel_noise_density_mps2_per_rthz", "m/s^2/sqrt(Hz)", nonneg=True
        ),
        accel_bias_mps2=se.float("accel_bias_mps2", "m/s^2", nonneg=True),
        imu_rate_hz=se.int("imu_rate_hz", "Hz", min=1, max=100_000),
    )
    if 1_000_000_000 % sensors.imu_rate_hz:
        raise se.error("imu_rate_hz", "must give a whole number of nanoseconds per sample")
    se.done()

    sim = root.table("sim")
    substep_us = sim.float("substep_us", "us", positive=True)
    substep_ns = round(substep_us * 1e3)
    if abs(substep_ns - substep_us * 1e3) > 1e-6:
        # that it divides the control period is checked where the period is known (tools/)
        raise sim.error("substep_us", f"must be a whole number of ns (got {substep_us})")
    gravity = sim.float("gravity_mps2", "m/s^2", nonneg=True)
    sim.done()
    root.done()

    omega = _max_strut_omega(
        geo, plate_mass, plate_inertia, act.brake_stiffness + strut.endstop_stiffness
    )
    if omega * substep_ns * 1e-9 > MAX_OMEGA_DT:
        raise sim.error(
            "substep_us",
            f"is too coarse for the strut stiffness (omega*dt = {omega * substep_ns * 1e-9:.2f}, "
            f"must be <= {MAX_OMEGA_DT}; lower the substep or the brake/end-stop stiffness)",
        )

    return RobotParams(
        geometry=geo,
        plate_mass_kg=plate_mass,
        plate_inertia_kgm2=plate_inertia,
        body=body,
        wheel=wheel,
        strut=strut,
        actuator=act,
        contact=contact,
        sensors=sensors,
        substep_ns=substep_ns,
        gravity_mps2=gravity,
        source=source,
        records=tuple(root.records),
    )


def _check_inertia(table: Table, diag: np.ndarray, key: str = "inertia_kgm2") -> None:
    # Principal moments of a real body obey the triangle inequality (I1 <= I2 + I3, ...);
    # k^2 = I/m obeys the same.
    s = diag.sum()
    if np.any(2.0 * diag > s + 1e-12):
        raise table.error(
            key, f"is not physically possible (triangle inequality fails: {diag.tolist()})"
        )


def _check_stroke(table: Table, geo: LegGeometry, strut: StrutParams) -> None:
    if strut.max_length_m <= strut.min_length_m:
        raise table.error("max_length_m", f"must exceed min_length_m ({strut.min_length_m})")
    for dz in (-Z_TRAVEL_M, 0.0, Z_TRAVEL_M):
        p = np.array([0.0, 0.0, -geo.neutral_height_m + dz])
        lengths, _, _ = geometry.strut_vectors(geo.a, geo.b, p, np.eye(3))
        if lengths.min() <= strut.min_length_m:
            raise table.error(
                "min_length_m",
                f"leaves no room for {Z_TRAVEL_M} m of Z travel (needs < {lengths.min():.4f} m)",
            )
        if lengths.max() >= strut.max_length_m:
            raise table.error(
                "max_length_m",
                f"leaves no room for {Z_TRAVEL_M} m of Z travel (needs > {lengths.max():.4f} m)",
            )


def _max_strut_omega(geo: LegGeometry, mass: float, inertia: np.ndarray, k_strut: float) -> float:
    """Highest natural frequency (rad/s) of a plate on six struts of stiffness k_strut."""
    jac = geometry.jacobian(geo.a, geo.b, np.array([0.0, 0.0, -geo.neutral_height_m]), np.eye(3))
    m_isqrt = 1.0 / np.sqrt(np.r_[mass, mass, mass, inertia])
    k = k_strut * (jac @ jac.T)
    return float(np.sqrt(np.linalg.eigvalsh(m_isqrt[:, None] * k * m_isqrt[None, :]).max()))
