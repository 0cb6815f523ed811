"""`wheelleg geometry`, `wheelleg ik`, `wheelleg fk` (tools/commands/{geometry,ik,fk}.py)."""

import json
import math

import numpy as np
import pytest

from firmware.kinematics import inverse_kinematics
from firmware.params import load_params
from tools.cli import main

GEOM = load_params().geometry
# hand value: each strut spans 40 deg between joint circles of radius 0.244 m and 0.170 m
L_NEUTRAL = math.sqrt(
    0.976**2 + 0.244**2 + 0.170**2 - 2 * 0.244 * 0.170 * math.cos(math.radians(40))
)


def _json_last(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_ik_prints_six_lengths(capsys):
    assert main(["ik", "0", "0", "-0.976", "0", "0", "0", "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count(" m ") == 6
    data = _json_last(out)
    np.testing.assert_allclose(data["lengths_m"], L_NEUTRAL, rtol=1e-12)


def test_fk_inverts_ik(capsys):
    q = [0.05, -0.04, -0.9, 0.1, -0.05, 0.03]
    L, _ = inverse_kinematics(GEOM, np.array(q))
    args = ["fk", *map(repr, L.tolist()), "--guess", "0", "0", "-0.976", "0", "0", "0", "--json"]
    assert main(args) == 0
    data = _json_last(capsys.readouterr().out)
    np.testing.assert_allclose(data["pose"], q, atol=1e-9)
    assert data["status"] == "converged" and data["iterations"] >= 1


def test_fk_failure_is_one_line_and_exit_2(capsys):
    L, _ = inverse_kinematics(GEOM, np.array([0.15, -0.15, -0.86, 0.15, -0.15, 0.1]))
    assert main(["fk", *map(repr, L.tolist()), "--max-iter", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("wheelleg fk: error: forward kinematics did not converge")
    assert "\n" not in err


def test_fk_singular_is_reported(capsys):
    q = np.array([0, 0, -0.976, 0, math.pi / 2 - 1e-10, 0])
    L, _ = inverse_kinematics(GEOM, q)
    assert main(["fk", *map(repr, L.tolist()), "--guess", *map(repr, q.tolist())]) == 2
    assert "singular" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [["ik", "0", "0", "abc", "0", "0", "0"], ["fk", "1", "1", "1", "1", "1", "nan"],
     ["ik", "0", "0", "-0.9", "0", "0"]],
)
def test_bad_numbers_are_usage_errors(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"wheelleg {argv[0]}: error: ")


def test_negative_lengths_are_refused(capsys):
    assert main(["fk", "1", "1", "1", "1", "1", "-0.5"]) == 2
    assert "unreachable: L6 = -0.5 m outside" in capsys.readouterr().err


def test_ik_of_a_pose_beyond_the_stroke_is_refused_naming_the_struts(capsys):
    assert main(["ik", "5", "0", "-0.98", "0", "0", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pose unreachable: L1 = 4.967 m" in err and "stroke 0.800..1.200 m" in err
    assert "\n" not in err


def test_ik_says_when_a_pose_is_outside_the_controllers_workspace(capsys):
    assert main(["ik", "0.25", "0", "-0.9", "0", "0", "0", "--json"]) == 0
    out = capsys.readouterr().out
    assert "outside the controller's workspace" in out and "x = 0.25 m not in [-0.2, 0.2]" in out
    assert _json_last(out)["in_workspace"] is False


def test_fk_of_lengths_beyond_the_stroke_is_refused(capsys):
    assert main(["fk", "100", "100", "100", "100", "100", "100"]) == 2
    assert "lengths unreachable" in capsys.readouterr().err


def test_bad_params_file_is_one_line(capsys, tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("[geometry]\n")
    assert main(["ik", "0", "0", "-0.976", "0", "0", "0", "--params", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "'geometry.base_joint_circle_diameter_mm' is missing" in err and "\n" not in err


def test_geometry_report(capsys):
    assert main(["geometry", "--samples", "50", "--json"]) == 0
    out = capsys.readouterr().out
    assert "strut length range" in out and "minimum time" in out
    data = _json_last(out)
    np.testing.assert_allclose(np.linalg.norm(data["base_joints_mm"], axis=1), 244.0)
    np.testing.assert_allclose(data["neutral_lengths_m"], L_NEUTRAL)
    ws = data["workspace"]
    assert ws["n_poses"] == 3**6 + 50
    assert ws["cond_min"] <= ws["cond_neutral"] <= ws["cond_max"]
    assert ws["length_min_m"] < L_NEUTRAL < ws["length_max_m"]
    step = data["min_step"]
    assert 0 < step["rise_time_10_90_s"] < step["min_time_s"]


def test_geometry_with_override(capsys):
    assert main(["geometry", "--samples", "0", "--set", "plate.mass_kg=12.844", "--json"]) == 0
    heavy = _json_last(capsys.readouterr().out)["min_step"]
    assert main(["geometry", "--samples", "0", "--json"]) == 0
    nominal = _json_last(capsys.readouterr().out)["min_step"]
    # twice the mass, nearly the same force margin: about sqrt(2) slower
    assert heavy["min_time_s"] / nominal["min_time_s"] == pytest.approx(math.sqrt(2), rel=0.02)
