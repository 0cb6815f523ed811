"""`speed-bumps` on the whole robot (tools/scenarios/speed_bumps.py).

CI runs a shortened course: bump 1 of the built-in profile (8 cm x 80 cm cosine hump under the
left wheels) moved to x = 1.5 m (tests/data/bump1_near.csv), so the hind wheel is off it at
~6.9 s. The three outer loops are compared on the same course and seed; the firmware has never
seen the other files of tests/data/ (ramp, washboard, a bump under the right wheels).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tools.cli import main
from tools.logtools.series import load_series

DATA = Path(__file__).resolve().parents[1] / "data"
NEAR = DATA / "bump1_near.csv"
SHORT = 7.2  # s: the hind wheel leaves bump 1 at ~6.9 s on bump1_near.csv


def _run(tmp_path: Path, capsys, name: str, *opts: str, terrain: Path = NEAR,
         duration: float = SHORT) -> dict:
    out = tmp_path / f"{name}.mcap"
    argv = ["run", "speed-bumps", "--duration", str(duration), "--out", str(out), "--no-plot",
            "--json", "--terrain", str(terrain), *opts]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def three_loops(tmp_path_factory):
    """adaptive / constant / off on bump 1 (left legs force-tracking: the paper's experiment)."""
    d = tmp_path_factory.mktemp("bumps")
    capsys = _Capture()
    out = {}
    for loop in ("adaptive", "constant", "off"):
        with capsys:
            out[loop] = _run(d, capsys, loop, "--impedance", loop)
    return out


class _Capture:
    """capsys is function-scoped: a module fixture captures the JSON line itself."""

    def __enter__(self):
        import contextlib
        import io

        self._buf = io.StringIO()
        self._ctx = contextlib.redirect_stdout(self._buf)
        self._ctx.__enter__()
        return self

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)

    def readouterr(self):
        class _R:
            out = self._buf.getvalue()

        return _R()


@pytest.mark.slow
def test_adaptive_beats_constant_beats_passive_on_attitude(three_loops):
    a, c, off = three_loops["adaptive"], three_loops["constant"], three_loops["off"]
    for m in (a, c, off):
        assert m["final_mode"] == "ACTIVE"
        assert m["bump1_time_s"] == m["bump1_time_s"]  # the whole bump was crossed (not NaN)
    assert a["roll_p2p_deg"] < c["roll_p2p_deg"] < off["roll_p2p_deg"]
    # with --legs left the pose-holding right legs set the pitch for both outer loops: equal
    # within 0.1 deg, and both far below the passive robot's
    assert a["pitch_p2p_deg"] < c["pitch_p2p_deg"] + 0.1
    assert max(a["pitch_p2p_deg"], c["pitch_p2p_deg"]) < off["pitch_p2p_deg"] / 3.0
    assert a["roll_p2p_deg"] < off["roll_p2p_deg"] / 3.0  # "by a wide margin"
    # half the paper's adaptive result (2.4 deg peak-to-peak in pitch and roll)
    assert a["pitch_p2p_deg"] < 1.2 and a["roll_p2p_deg"] < 1.2


@pytest.mark.slow
def test_adaptive_tracks_force_better_than_constant(three_loops):
    a, c = three_loops["adaptive"], three_loops["constant"]
    for leg in ("LF", "LH"):
        assert a[f"{leg}_force_rms_pct"] < c[f"{leg}_force_rms_pct"]
        # the target of docs/scenarios.md: under 5 % (figures in docs/tuning.md)
        assert a[f"{leg}_force_rms_pct"] < 5.0, a[f"{leg}_force_rms_pct"]
        # the leg really absorbed the 8 cm bump (it retracts: negative elongation)
        assert a[f"{leg}_elongation_bump1_cm"] < -6.0


@pytest.mark.slow
def test_body_yaw_is_damped_while_rolling(three_loops):
    # Without the IMU yaw damping (firmware/attitude.py) the body yawed at ~5 Hz once rolling
    # (yaw rate std 0.18 rad/s on this course) on the legs' lateral stiffness against the tyres,
    # and the left legs' support force swung with it (docs/controllers.md). Measured: 0.004.
    s = load_series(three_loops["adaptive"]["log"], ["/plant/truth"])
    t = s.t_s("/plant/truth")
    yaw_rate = s.field("/plant/truth", "body_twist")[t > 2.0, 5]
    assert yaw_rate.std() < 0.03, yaw_rate.std()


@pytest.mark.slow
def test_custom_terrain_is_used(three_loops):
    a = three_loops["adaptive"]
    # bump1_near.csv has one bump under the left wheels at 1.5..2.3 m, the built-in one two at
    # 2.5 and 8.0 m: the front wheel meets it ~4 s earlier than the built-in bump 1 (5.6 s)
    assert 3.0 < a["bump1_from_s"] < 4.2
    assert "bump2_time_s" not in a and "LF_elongation_bump2_cm" not in a


@pytest.mark.slow
@pytest.mark.parametrize("terrain, legs, duration", [
    ("washboard_left.csv", "left", 6.5),
    ("bump_right.csv", "all", 6.5),
])
def test_unseen_terrain_is_crossed_level(tmp_path, capsys, terrain, legs, duration):
    m = _run(tmp_path, capsys, terrain, "--legs", legs, terrain=DATA / terrain,
             duration=duration)
    assert m["final_mode"] == "ACTIVE"
    assert m["pitch_p2p_deg"] < 2.4 and m["roll_p2p_deg"] < 2.4, m


@pytest.mark.slow
def test_pose_holding_legs_stand_calm_beside_force_tracking_legs(tmp_path, capsys):
    # Standing in ACTIVE (drive from 1 s) with LF, LH force-tracking and the IMU roll feedback
    # on: the right legs once limit-cycled at ~38 Hz (support-force std ~195 N) because the
    # feedback held the body at the IMU's biased zero, rolling it at activation; the wheels crept
    # sideways and the tyres' lateral friction let go (docs/controllers.md). Measured now:
    # 20-27 N, mostly a slow sway of the load share.
    _run(tmp_path, capsys, "stand", terrain=NEAR, duration=0.95)
    s = load_series(tmp_path / "stand.mcap", ["/plant/truth"])
    t = s.t_s("/plant/truth")
    support = s.field("/plant/truth", "support_n")[(t > 0.5) & (t < 0.95)]
    assert support[:, 2:].std(axis=0).max() < 60.0, support.std(axis=0)


@pytest.mark.slow
def test_four_force_tracking_legs_stand_calm(tmp_path, capsys):
    # --legs all, standing in ACTIVE: the body sank (heave free) and from ~0.7 s the ~38 Hz
    # roll/lateral limit cycle set in (wheels sliding sideways at 100 mm/s, support-force std
    # 27-50 N over 0.5-0.95 s and growing, roll rate std 0.2 rad/s). Standing, either fix alone
    # ([attitude] heave hold or [control] free_tilt_xy_gain) keeps it calm over 0.95 s; rolling
    # needs the gain (next test). Measured now: 12-16 N, 0.002 rad/s.
    _run(tmp_path, capsys, "stand_all", "--legs", "all", terrain=NEAR, duration=0.95)
    s = load_series(tmp_path / "stand_all.mcap", ["/plant/truth"])
    t = s.t_s("/plant/truth")
    m = (t > 0.5) & (t < 0.95)
    support = s.field("/plant/truth", "support_n")[m]
    roll_rate = s.field("/plant/truth", "body_twist")[m, 3]
    assert support.std(axis=0).max() < 30.0, support.std(axis=0)
    assert roll_rate.std() < 0.02, roll_rate.std()


@pytest.mark.slow
def test_four_force_tracking_legs_hold_the_body_height_over_bump1(tmp_path, capsys):
    # --legs all: every leg's adaptive law integrates (type 2) and nothing else fixed the
    # height; the sum of the targets vs. the weight drove the body -10 cm / +11 cm within 5 s
    # (force RMS 12 / 12 / 17 / 17 %). With the heave hold and the lateral gain: body height
    # within 18 mm, force RMS 9.2-9.6 % (the rest is mostly the pitch load transfer the attitude
    # feedback commands: the drive ramp and the rolling drag; 3.3-3.8 % against target +
    # correction), roll 0.10 deg, pitch 0.72 deg (seed 1). With the heave hold but without
    # free_tilt_xy_gain the 36.6 Hz cycle is back on RF / RH: 16.6 / 16.4 %.
    m = _run(tmp_path, capsys, "all", "--legs", "all")
    assert m["final_mode"] == "ACTIVE"
    s = load_series(m["log"], ["/plant/truth"])
    t = s.t_s("/plant/truth")
    z = s.field("/plant/truth", "body_pose")[:, 2]
    assert np.abs(z[t > 0.3] - z[0]).max() < 0.04
    for leg in ("LF", "LH", "RF", "RH"):
        assert m[f"{leg}_force_rms_pct"] < 12.0, m
    assert m["roll_p2p_deg"] < 0.5 and m["pitch_p2p_deg"] < 1.2, m


def _error_line(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


@pytest.mark.parametrize("content, fragment", [
    ("x,z\n0,0\n", "header must be exactly 'x_m,z_left_m,z_right_m'"),
    ("x_m,z_left_m,z_right_m\n0.0,0.0\n", "row 2: expected 3 values"),
    ("x_m,z_left_m,z_right_m\n0.0,abc,0.0\n", "z_left_m is not a number"),
])
def test_bad_terrain_file_is_refused_with_one_line(tmp_path, capsys, content, fragment):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    line = _error_line(capsys, ["run", "speed-bumps", "--duration", "0.1", "--no-plot",
                                "--out", str(tmp_path / "x.mcap"), "--terrain", str(bad)])
    assert line.startswith("wheelleg run: error:") and fragment in line, line


@pytest.mark.parametrize("opt, fragment", [
    (["--terrain", "no/such/file.csv"], "terrain file not found"),
    (["--set", "scenario.bogus=1"], "bogus"),
    (["--set", "scenario.legs=three"], "legs"),
])
def test_bad_scenario_options_are_refused(tmp_path, capsys, opt, fragment):
    line = _error_line(capsys, ["run", "speed-bumps", "--duration", "0.1", "--no-plot",
                                "--out", str(tmp_path / "x.mcap"), *opt])
    assert fragment in line, line


@pytest.mark.parametrize("opt", [["--impedance", "stiff"], ["--legs", "three"], ["--bogus"]])
def test_unknown_choices_are_usage_errors(capsys, opt):
    with pytest.raises(SystemExit) as info:  # argparse's usage error, as every verb's
        main(["run", "speed-bumps", "--no-plot", *opt])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    # choices are checked by the verb's parser, an unknown flag by the top-level one
    assert err[-1].startswith(("wheelleg run: error: ", "wheelleg: error: ")), err[-1]
    assert opt[-1] in err[-1]
