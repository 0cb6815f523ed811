"""plant/params.py: the true robot's file is read, converted to SI and validated key by key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError
from plant.params import DEFAULT_PATH, load_robot


def test_packaged_file_loads_in_si(params):
    assert params.geometry.neutral_height_m == pytest.approx(0.976)
    assert np.linalg.norm(params.geometry.a[0]) == pytest.approx(0.244)
    assert np.linalg.norm(params.geometry.b[0]) == pytest.approx(0.170)
    assert params.wheel.radius_m == pytest.approx(0.127)
    assert params.substep_ns == 250_000
    # each leg carries ~620 N standing: the whole robot weighs ~4 x 620 N
    assert params.body.total_mass_kg * params.gravity_mps2 / 4 == pytest.approx(620.0, rel=0.01)
    assert params.body.mass_kg == pytest.approx(
        params.body.total_mass_kg - 4 * params.plate_mass_kg
    )
    assert params.actuator.silence_timeout_ns == 20_000_000
    assert params.wheel.wheel_torque_limit_nm == pytest.approx(52.0)


def test_body_inertia_is_the_documented_box(params):
    m = params.body.mass_kg
    box = m / 12 * np.array([0.8**2 + 0.35**2, 1.2**2 + 0.35**2, 1.2**2 + 0.8**2])
    np.testing.assert_allclose(params.body.inertia_kgm2, box, rtol=2e-3)


def test_body_inertia_moves_with_the_body_mass():
    nominal = load_robot()
    heavy = load_robot(overrides=["body.total_mass_kg=303.36"])  # x 1.2
    ratio = heavy.body.mass_kg / nominal.body.mass_kg
    assert ratio > 1.2  # the plates' mass is not scaled: the body alone grows more
    np.testing.assert_allclose(heavy.body.inertia_kgm2, ratio * nominal.body.inertia_kgm2,
                               rtol=1e-12)


def test_sideways_com_moves_the_leg_frames_in_y():
    nominal = load_robot()
    left = load_robot(overrides=["body.com_lateral_m=0.05"])
    d = left.body.leg_offsets() - nominal.body.leg_offsets()
    np.testing.assert_allclose(d[:, 1], -0.05, atol=1e-15)  # CoM left = the legs further right
    np.testing.assert_allclose(d[:, [0, 2]], 0.0, atol=1e-15)


def test_overrides_go_through_the_same_checks():
    p = load_robot(overrides=["sim.substep_us=125"])
    assert p.substep_ns == 125_000
    with pytest.raises(ConfigError, match=r"'plate.mass_kg' must be positive"):
        load_robot(overrides=["plate.mass_kg=-1.0"])


def _edit(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_PATH.read_text()
    assert old in text, old
    out = tmp_path / "robot.toml"
    out.write_text(text.replace(old, new, 1))
    return out


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("mass_kg = 6.422", "", r"'plate.mass_kg' is missing"),
        ("mass_kg = 6.422", 'mass_kg = "heavy"', r"'plate.mass_kg' must be a number"),
        ("mass_kg = 6.422", "mass_kg = -6.422", r"'plate.mass_kg' must be positive"),
        ("total_mass_kg = 252.8", "total_mass_kg = 20.0", r"'body.total_mass_kg' must exceed"),
        (
            "inertia_kgm2 = [0.32, 0.32, 0.64]",
            "inertia_kgm2 = [0.1, 0.1, 0.64]",
            r"'plate.inertia_kgm2' is not physically possible",
        ),
        (
            "inertia_kgm2 = [0.32, 0.32, 0.64]",
            "inertia_kgm2 = [0.32, 0.0, 0.64]",
            r"'plate.inertia_kgm2' must be positive",
        ),
        (
            "com_lateral_m = 0.0",
            "com_lateral_m = -0.45",
            r"'body.com_lateral_m' puts the CoM outside the track",
        ),
        (
            "gyration_radii_m = [0.25208, 0.36084, 0.41633]",
            "gyration_radii_m = [0.25208, 0.36084, 0.7]",
            r"'body.gyration_radii_m' is not physically possible",
        ),
        (
            "gravity_mps2 = 9.81",
            "gravity_mps2 = 9.81\ncolour = 1",
            r"'sim.colour' is not a known parameter",
        ),
        (
            "min_length_m = 0.80",
            "min_length_m = 0.90",
            r"'strut.min_length_m' leaves no room for 0.12 m of Z travel",
        ),
        ("max_length_m = 1.20", "max_length_m = 1.05", r"'strut.max_length_m' leaves no room"),
        (
            "substep_us = 250.0",
            "substep_us = 250.0001",
            r"'sim.substep_us' must be a whole number of ns",
        ),
        (
            "substep_us = 250.0",
            "substep_us = 500.0",
            r"'sim.substep_us' is too coarse for the strut stiffness",
        ),
        (
            "plate_joint_angles_deg = [50.0, 70.0, 170.0, 190.0, 290.0, 310.0]",
            "plate_joint_angles_deg = [10.0, 110.0, 130.0, 230.0, 250.0, 350.0]",
            r"'geometry.plate_joint_angles_deg' with the base joint angles makes the leg singular",
        ),
        (
            "dynamic_friction_coeff = 0.05",
            "dynamic_friction_coeff = 0.5",
            r"'actuator.dynamic_friction_coeff' must not exceed",
        ),
        (
            "imu_rate_hz = 1000",
            "imu_rate_hz = 3000",
            r"'sensors.imu_rate_hz' must give a whole number",
        ),
    ],
)
def test_bad_files_are_refused_with_one_line_naming_the_key(tmp_path, old, new, message):
    path = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError, match=message) as info:
        load_robot(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("robot.toml: ")


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match=re.escape("file not found")):
        load_robot(tmp_path / "nope.toml")
