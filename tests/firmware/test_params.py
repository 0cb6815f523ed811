"""firmware/params.py: loading and validating firmware/params.toml (geometry, plate in detail)."""

import numpy as np
import pytest

from firmware.params import DEFAULT_PATH, load_params
from hal.errors import ConfigError

GOOD = {
    "base_joint_circle_diameter_mm": "488.0",
    "plate_joint_circle_diameter_mm": "340.0",
    "neutral_height_mm": "976.0",
    "base_joint_angles_deg": "[10.0, 110.0, 130.0, 230.0, 250.0, 350.0]",
    "plate_joint_angles_deg": "[50.0, 70.0, 170.0, 190.0, 290.0, 310.0]",
    "mass_kg": "6.422",
    "inertia_kgm2": "[0.32, 0.32, 0.64]",
}
GEOMETRY_KEYS = list(GOOD)[:5]


def _write(tmp_path, extra="", drop=(), **changes):
    values = {**GOOD, **changes}
    lines = ["[geometry]"]
    lines += [f"{k} = {values[k]}" for k in GEOMETRY_KEYS if k not in drop]
    lines += ["", "[plate]"]
    lines += [f"{k} = {values[k]}" for k in ("mass_kg", "inertia_kgm2") if k not in drop]
    path = tmp_path / "params.toml"
    path.write_text("\n".join(lines) + "\n" + _OTHER_TABLES + extra)
    return path


# every table after [plate] of the packaged file (other owners' tables), unchanged
_DEFAULT_TEXT = DEFAULT_PATH.read_text()
_OTHER_TABLES = _DEFAULT_TEXT[_DEFAULT_TEXT.index("\n[", _DEFAULT_TEXT.index("[plate]")):]


def _refused(path, *fragments):
    with pytest.raises(ConfigError) as info:
        load_params(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    for frag in fragments:
        assert frag in msg, msg
    return msg


def test_packaged_file_loads_table1_values():
    p = load_params()
    assert p.source == str(DEFAULT_PATH)
    assert p.plate.mass_kg == 6.422
    np.testing.assert_array_equal(p.plate.inertia, np.diag([0.32, 0.32, 0.64]))
    assert p.geometry.neutral_height_m == pytest.approx(0.976)
    np.testing.assert_allclose(np.linalg.norm(p.geometry.base_joints, axis=1), 0.244)
    np.testing.assert_allclose(np.linalg.norm(p.geometry.plate_joints, axis=1), 0.170)
    np.testing.assert_allclose(p.geometry.base_joints[1, :2],
                               0.244 * np.array([np.cos(np.radians(110)), np.sin(np.radians(110))]))
    keys = {r.key: r.unit for r in p.records}
    assert keys["geometry.neutral_height_mm"] == "mm"
    assert keys["plate.mass_kg"] == "kg"


def test_unknown_table_and_key_are_refused(tmp_path):
    _refused(_write(tmp_path, extra="\n[mpcc]\nnp = 5\n"), "'mpcc' is not a known parameter")
    bad = _write(tmp_path).read_text().replace("[mpc]", "[mpc]\nweird_key = true", 1)
    (tmp_path / "params.toml").write_text(bad)
    _refused(tmp_path / "params.toml", "'mpc.weird_key' is not a known parameter")


def test_overrides_pass_through_validation(tmp_path):
    assert load_params(overrides=["plate.mass_kg=7"]).plate.mass_kg == 7.0
    with pytest.raises(ConfigError, match=r"'plate\.mass_kg' must be positive"):
        load_params(overrides=["plate.mass_kg=-1.0"])
    with pytest.raises(ConfigError, match=r"unknown key 'plate\.mas_kg'"):
        load_params(overrides=["plate.mas_kg=1.0"])


def test_missing_key(tmp_path):
    path = _write(tmp_path, drop=("neutral_height_mm",))
    _refused(path, "'geometry.neutral_height_mm' is missing")


def test_missing_table(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[geometry]\n")
    _refused(path, "'geometry.base_joint_circle_diameter_mm' is missing")
    path.write_text(_write(tmp_path).read_text().split("[plate]")[0])
    _refused(path, "'plate' is missing")


def test_wrong_type(tmp_path):
    _refused(_write(tmp_path, mass_kg='"heavy"'), "'plate.mass_kg' must be a number")
    _refused(_write(tmp_path, base_joint_angles_deg="[10, 20]"),
             "'geometry.base_joint_angles_deg' must have 6 elements")


def test_negative_mass(tmp_path):
    _refused(_write(tmp_path, mass_kg="-6.4"), "'plate.mass_kg' must be positive")


@pytest.mark.parametrize("inertia", ["[0.32, 0.0, 0.64]", "[0.32, -0.32, 0.64]"])
def test_non_positive_definite_inertia(tmp_path, inertia):
    path = _write(tmp_path, inertia_kgm2=inertia)
    _refused(path, "'plate.inertia_kgm2' must be positive definite")


def test_inertia_that_no_body_has(tmp_path):
    _refused(_write(tmp_path, inertia_kgm2="[0.1, 0.1, 0.5]"),
             "'plate.inertia_kgm2' is not the inertia of a rigid body")


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("base_joint_circle_diameter_mm", "0.0", "must be positive"),
        ("plate_joint_circle_diameter_mm", "-340.0", "must be positive"),
        # zero height with these joint circles would make struts that are not there at all
        ("neutral_height_mm", "0.0", "must be positive"),
        ("base_joint_angles_deg", "[10.0, 110.0, 110.0, 230.0, 250.0, 350.0]", "6 distinct"),
        ("plate_joint_angles_deg", "[50.0, 70.0, 170.0, 190.0, 290.0, 410.0]", "6 distinct"),
    ],
)
def test_impossible_geometry(tmp_path, key, value, fragment):
    _refused(_write(tmp_path, **{key: value}), f"'geometry.{key}'", fragment)


def test_singular_layout_is_refused(tmp_path):
    same = "[0.0, 60.0, 120.0, 180.0, 240.0, 300.0]"
    path = _write(tmp_path, base_joint_angles_deg=same, plate_joint_angles_deg=same,
                  plate_joint_circle_diameter_mm="488.0")
    _refused(path, "'geometry.plate_joint_angles_deg'", "singular")


def test_unknown_key_in_owned_table(tmp_path):
    path = _write(tmp_path)
    path.write_text(path.read_text().replace("[plate]", "[plate]\ncolour = 1"))
    _refused(path, "'plate.colour' is not a known parameter")


def test_bad_file(tmp_path):
    _refused(tmp_path / "nope.toml", "file not found")


def test_eq40_is_checked_at_the_period_the_run_gives():
    # eta = 0.1: inside Eq. (40) at 3 ms (bound 0.18), outside at 0.5 ms (0.036); the file has no
    # period of its own, so without one only the run's period decides
    over = ["impedance.adaptive.eta=0.1"]
    assert load_params(overrides=over, period_s=0.003).controllers.adaptive.eta == 0.1
    assert load_params(overrides=over).controllers.adaptive.eta == 0.1
    with pytest.raises(ConfigError, match=r"'impedance.adaptive.eta'.*Eq. \(40\)"):
        load_params(overrides=over, period_s=0.0005)


def test_the_strut_force_limit_is_the_named_hardwares():
    from hal.config import load_toml

    doc = load_toml(DEFAULT_PATH)["drives"]
    for hw in ("rig", "robot"):
        mpc = load_params(hardware=hw).controllers.mpc
        lim = doc[hw]["force_limit_n"]
        assert (mpc.u_min_n, mpc.u_max_n) == (-lim, lim)
    assert doc["robot"]["force_limit_n"] > doc["rig"]["force_limit_n"]  # the rig is the paper's
    assert load_params().hardware == "rig"
    over = load_params(overrides=["drives.robot.force_limit_n=900.0"], hardware="robot")
    assert over.controllers.mpc.u_max_n == 900.0
    with pytest.raises(ConfigError, match=r"'drives.tank' is not a known hardware") as info:
        load_params(hardware="tank")
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=r"'drives.rig.force_limit_n' must be positive"):
        load_params(overrides=["drives.rig.force_limit_n=0.0"])
    # the limit's one owner: [mpc] refuses a copy
    with pytest.raises(ConfigError, match=r"unknown key 'mpc.u_max_n'"):
        load_params(overrides=["mpc.u_max_n=700.0"])
