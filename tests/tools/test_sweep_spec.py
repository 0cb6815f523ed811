"""Sweep files: parsing, expansion into points, per-point validation, criteria (no runs)."""

from __future__ import annotations

import re
import shlex
import tomllib

import pytest

from plant.params import DEFAULT_PATH as ROBOT_TOML
from tools.cli import build_parser, main
from tools.commands.run import robot_overrides
from tools.errors import UsageError
from tools.sweep.criteria import parse_criterion, pass_fraction
from tools.sweep.plan import plan
from tools.sweep.summary import summarize
from tools.sweep.sweep_spec import load_spec

BASE = """
scenario = "speed-bumps"
seed = 7
seeds = 2
duration_s = 0.5
samples = 3
[grid]
impedance = ["adaptive", "constant"]
[random]
mass = { dist = "uniform", low = 0.8, high = 1.2, apply = "scale", keys = [MASS] }
"plant.body.com_forward_m" = { dist = "normal", mean = 0.0, std = 0.01, apply = "offset" }
""".replace("MASS", '"plant.body.total_mass_kg"')


def _spec(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _robot():
    with ROBOT_TOML.open("rb") as fh:
        return tomllib.load(fh)


def test_points_are_the_product_and_apply_scale_and_offset_to_the_files_nominal(tmp_path):
    pts = plan(load_spec(_spec(tmp_path, BASE)))
    assert len(pts) == 2 * 3 * 2
    robot = _robot()
    mass, com = robot["body"]["total_mass_kg"], robot["body"]["com_forward_m"]
    for p in pts:
        over = dict(o.split("=", 1) for o in p.run.overrides)
        assert float(over["plant.body.total_mass_kg"]) == mass * p.axes["mass"]
        assert float(over["plant.body.com_forward_m"]) == com + p.axes["plant.body.com_forward_m"]
        assert over["scenario.impedance"] == f'"{p.axes["impedance"]}"'
        assert 0.8 <= p.axes["mass"] <= 1.2
    assert len({p.point_id for p in pts}) == len(pts)
    # the replicates of one sample meet different noise; the grid values meet the same noise
    by = {(p.axes["impedance"], p.axes["sample"], p.axes["replicate"]): p.seed for p in pts}
    assert by[("adaptive", 0, 0)] == by[("constant", 0, 0)]
    assert by[("adaptive", 0, 0)] != by[("adaptive", 0, 1)]
    assert by[("adaptive", 0, 0)] != by[("adaptive", 1, 0)]


def test_plan_is_deterministic_and_an_added_axis_leaves_the_other_draws(tmp_path):
    a = plan(load_spec(_spec(tmp_path, BASE)))
    b = plan(load_spec(_spec(tmp_path, BASE)))
    assert [(p.point_id, p.run.overrides, p.seed) for p in a] == [
        (p.point_id, p.run.overrides, p.seed) for p in b
    ]
    extra = BASE + '"plant.contact.friction_coeff" = { dist = "uniform", low = 0.6, high = 0.9 }\n'
    c = plan(load_spec(_spec(tmp_path, extra, "t.toml")))
    assert [p.axes["mass"] for p in a] == [p.axes["mass"] for p in c]
    other = plan(load_spec(_spec(tmp_path, BASE.replace("seed = 7", "seed = 8"), "u.toml")))
    assert [p.axes["mass"] for p in a] != [p.axes["mass"] for p in other]


def test_a_points_command_line_parses_back_to_the_same_run(tmp_path):
    spec = BASE + '[terrain]\nfiles = ["data/bump.csv", "speed-bumps"]\n'
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "bump.csv").write_text("x_m,z_left_m,z_right_m\n0,0,0\n1,0.01,0\n")
    pts = plan(load_spec(_spec(tmp_path, spec)))
    assert {p.axes["terrain"] for p in pts} == {"data/bump.csv", "speed-bumps"}
    for p in pts[:: len(pts) // 5]:
        args = build_parser().parse_args(shlex.split(p.command())[1:])
        req = p.request(None)
        assert args.scenario == req.scenario and args.seed == req.seed
        assert args.duration == req.duration_s and args.overrides == list(req.overrides)
        assert robot_overrides(args) == list(req.extra_scenario_options)


BAD = [
    ('"plant.body.mass_kg" = [1.0, 2.0]', "unknown key 'body.mass_kg'"),
    ('"mpc.np" = [5, 0]', "'mpc.np' must be >= 2"),
    ('impedance = ["adaptive", "stiff"]', "impedance"),
    ('"plant.body.com_forward_m" = { values = [1, 2], apply = "scale", bogus = 1 }', "bogus"),
    ('"plant.sensors.load_cell_bias_n" = { values = ["a"], apply = "scale" }', "needs numbers"),
]


@pytest.mark.parametrize(("grid", "expected"), BAD)
def test_a_bad_spec_is_one_line_and_exit_2_before_anything_runs(tmp_path, capsys, grid, expected):
    p = _spec(tmp_path, f'scenario = "speed-bumps"\nseed = 1\nduration_s = 0.3\n[grid]\n{grid}\n')
    out = tmp_path / "r.parquet"
    assert main(["sweep", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err and "Traceback" not in err, err
    assert not out.exists()


def test_a_random_draw_out_of_range_is_refused_naming_the_point(tmp_path, capsys):
    text = (
        'scenario = "speed-bumps"\nseed = 1\nsamples = 50\n[random]\n'
        'mass = { dist = "normal", mean = 0.0, std = 200.0, keys = ["plant.body.total_mass_kg"] }\n'
    )
    assert main(["sweep", str(_spec(tmp_path, text)), "--out", str(tmp_path / "r.parquet")]) == 2
    err = capsys.readouterr().err
    assert "point " in err and "must be positive" in err and err.count("\n") == 1, err


def test_spec_structure_errors(tmp_path):
    cases = {
        'scenario = "speed-bumps"\nseed = 1\ncolour = 3\n': "colour",
        'scenario = "nope"\nseed = 1\n': "unknown scenario",
        'scenario = "speed-bumps"\nseed = 1\nsamples = 3\n': "needs a [random]",
        'scenario = "speed-bumps"\nseed = 1\n[grid]\nseed = [1, 2]\n': "reserved",
        'scenario = "speed-bumps"\nseed = 1\nset = ["mpc.np=5"]\n[grid]\n"mpc.np" = [3]\n': "both",
        'scenario = "speed-bumps"\nseed = 1\n[terrain]\nfolder = "nowhere"\n': "not a folder",
    }
    from hal.errors import WheellegError

    for text, expected in cases.items():
        with pytest.raises(WheellegError, match=re.escape(expected)):
            plan(load_spec(_spec(tmp_path, text)))


def test_criteria_parse_safely_and_judge_failed_and_missing_values_as_failing():
    c = parse_criterion("pitch_p2p_deg < 1.2")
    assert (c.metric, c.op, c.threshold) == ("pitch_p2p_deg", "<", 1.2)
    for bad in ("__import__('os').system('x') < 1", "a < b", "pitch < 1 or 1", "x<"):
        with pytest.raises(UsageError):
            parse_criterion(bad)
    rows = [
        {"status": "ok", "pitch_p2p_deg": 1.0},
        {"status": "ok", "pitch_p2p_deg": 1.2},
        {"status": "ok", "pitch_p2p_deg": None},
        {"status": "failed"},
        {"status": "ok", "pitch_p2p_deg": 0.1, "final_mode": "FAULT"},
        {"status": "ok", "pitch_p2p_deg": 0.1, "final_mode": "STANDBY",
         "final_reason": "oscillation: body rate beyond its limit; struts braked"},
    ]
    assert pass_fraction(rows, [c]) == 1 / 6
    assert pass_fraction(rows, [parse_criterion("pitch_p2p_deg <= 1.2")]) == 2 / 6


def test_summary_worst_follows_the_criterion_else_the_largest_magnitude():
    rows = [
        {"status": "ok", "point": i, "command": f"c{i}", "m": v}
        for i, v in enumerate([0.0, 5.0, 5.1, -5.3, 5.2])
    ]
    rows.append({"status": "failed", "point": 5, "command": "c5"})
    (s,) = summarize(rows, ["m"])
    assert (s.worst_point, s.median, s.n) == (3, 5.0, 5)
    (s,) = summarize(rows, ["m"], [parse_criterion("m < 2")])
    assert s.worst_point == 4 and s.worst_command == "c4"
    (s,) = summarize(rows, ["m"], [parse_criterion("m > 0")])
    assert s.worst_point == 3


def test_points_subset_parses_ranges_and_refuses_indices_outside_the_plan():
    from tools.sweep.execute import parse_points

    assert parse_points("0-2,7", 10) == {0, 1, 2, 7}
    for bad in ("3-1", "10", "a", "-1"):
        with pytest.raises(UsageError):
            parse_points(bad, 10)


OFAT = """
scenario = "speed-bumps"
seed = 7
run_seeds = [1]
duration_s = 0.5
[grid]
legs = ["left", "all"]
[one_at_a_time]
mass = { values = [0.8, 1.2], apply = "scale", keys = ["plant.body.total_mass_kg"] }
"plant.body.com_lateral_m" = { values = [0.05], apply = "offset" }
speed = { values = [0.3], keys = ["speed_mps"] }
seed = [2, 3]
"""


def test_one_at_a_time_is_the_nominal_then_each_axis_alone_then_the_seeds(tmp_path):
    pts = plan(load_spec(_spec(tmp_path, OFAT)))
    assert len(pts) == 2 * (1 + 2 + 1 + 1 + 2)
    robot = _robot()
    mass, lat = robot["body"]["total_mass_kg"], robot["body"]["com_lateral_m"]
    left = [p for p in pts if p.axes["legs"] == "left"]
    assert [p.axes["factor"] for p in left] == [
        "nominal", "mass=0.8", "mass=1.2", "plant.body.com_lateral_m=0.05", "speed=0.3",
        "seed=2", "seed=3",
    ]
    for p in left:
        over = dict(o.split("=", 1) for o in p.run.overrides)
        moved = set(over) - {"scenario.legs"}
        f = p.axes["factor"]
        if f.startswith("mass="):
            assert moved == {"plant.body.total_mass_kg"}
            assert float(over["plant.body.total_mass_kg"]) == mass * p.axes["mass"]
            assert p.axes["plant.body.com_lateral_m"] == 0.0 and p.axes["speed"] is None
        elif f.startswith("plant.body.com_lateral_m"):
            assert moved == {"plant.body.com_lateral_m"}
            assert float(over["plant.body.com_lateral_m"]) == lat + 0.05
            assert p.axes["mass"] == 1.0
        elif f == "speed=0.3":
            assert moved == {"scenario.speed_mps"} and float(over["scenario.speed_mps"]) == 0.3
        else:
            assert moved == set()  # the nominal robot: no key of any axis is set
        assert p.seed == (int(f.split("=")[1]) if f.startswith("seed=") else 1)
    assert len({p.point_id for p in pts}) == len(pts)


def test_one_at_a_time_levels_share_the_noise_of_the_nominal(tmp_path):
    text = OFAT.replace("run_seeds = [1]\n", "").replace("seed = [2, 3]\n", "")
    pts = plan(load_spec(_spec(tmp_path, text)))
    assert len({p.seed for p in pts}) == 1


def test_one_at_a_time_spec_errors(tmp_path):
    base = 'scenario = "speed-bumps"\nseed = 1\n'
    cases = {
        base + "[one_at_a_time]\n": "at least one axis",
        base + '[one_at_a_time]\nm = { values = [1.0, 1.2], apply = "scale", '
        'keys = ["plant.body.total_mass_kg"] }\n': "lists the nominal",
        base + '[one_at_a_time]\n"plant.body.com_lateral_m" = { values = [0.0], '
        'apply = "offset" }\n': "lists the nominal",
        base + "seeds = 2\n[one_at_a_time]\nseed = [2]\n": "one run seed per point",
        base + "[one_at_a_time]\nseed = [2, 2]\n": "distinct",
        base + 'samples = 2\n[random]\nm = { dist = "uniform", low = 0.9, high = 1.1 }\n'
        '[one_at_a_time]\nseed = [2]\n': "either [random] or [one_at_a_time]",
        base + '[one_at_a_time]\ncontroller = ["pi"]\n': "run option",
        base + '[one_at_a_time]\n"plant.body.mass_kg" = [1.0]\n': "unknown key 'body.mass_kg'",
    }
    from hal.errors import WheellegError

    for text, expected in cases.items():
        with pytest.raises(WheellegError, match=re.escape(expected)):
            plan(load_spec(_spec(tmp_path, text)))


@pytest.mark.parametrize("name", ["envelope.toml", "envelope-ofat.toml", "robustness.toml"])
def test_the_shipped_sweeps_plan_and_validate(name):
    from pathlib import Path

    spec = load_spec(Path(__file__).parents[2] / "sweeps" / name)
    pts = plan(spec)  # every point through the run path's own validation
    assert len({p.point_id for p in pts}) == len(pts)
    if spec.ofat:
        assert [p.axes["factor"] for p in pts[:1]] == ["nominal"]
        assert not [o for o in pts[0].run.overrides if not o.startswith("scenario.legs")]
