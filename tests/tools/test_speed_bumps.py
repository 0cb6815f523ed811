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


def _run(tmp_path: Path, capsys, name: str, *opts: str, terrain: Path | None = NEAR,
         duration: float = SHORT) -> dict:
    """One `wheelleg run speed-bumps` on `terrain` (None: the scenario's bumps); its metrics."""
    out = tmp_path / f"{name}.mcap"
    ground = () if terrain is None else ("--terrain", str(terrain))
    argv = ["run", "speed-bumps", "--duration", str(duration), "--out", str(out), "--no-plot",
            "--json", *ground, *opts]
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
    for m in (a, c):
        assert m["bump1_time_s"] > 0.0  # the whole bump was crossed
    # the pose-holding robot climbs slower (measured: over the bump in 3.53 s, against 3.41 s; with
    # a P-only wheel speed loop its hind wheel was still on the bump at 7.2 s)
    assert off["bump1_time_s"] > max(a["bump1_time_s"], c["bump1_time_s"])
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



# A joint envelope draw (sweeps/envelope.toml, random sample 1): 7 % heavier, CoM 5.5 cm forward
# and 3 cm right, stiff tyres and carcass, slow drives, sticky struts, biased IMU, 0.86 m/s.
HEAVY_STIFF = {
    "plant.body.total_mass_kg": 271.7, "plant.body.com_forward_m": 0.0554,
    "plant.body.com_lateral_m": -0.0306, "plant.contact.tire_stiffness_n_per_m": 246400.0,
    "plant.contact.tire_damping_n_s_per_m": 1155.0,
    "plant.contact.lateral_stiffness_n_per_m": 169800.0,
    "plant.contact.longitudinal_stiffness_n_per_m": 254700.0,
    "plant.actuator.current_loop_tau_s": 0.00202, "plant.sensors.load_cell_bias_n": 19.2,
    "plant.sensors.load_cell_noise_n": 2.85, "plant.sensors.gyro_bias_radps": 0.00138,
    "plant.sensors.accel_bias_mps2": 0.1835, "plant.actuator.static_friction_coeff": 0.168,
    "plant.actuator.dynamic_friction_coeff": 0.084, "plant.actuator.friction_floor_n": 3.36,
    "scenario.speed_mps": 0.862,
}


def _sets(values: dict) -> list[str]:
    return [a for k, v in values.items() for a in ("--set", f"{k}={v!r}")]


def _body_rate_after(log: str, after_s: float, axis: int) -> np.ndarray:
    """The true body twist component `axis` (3 roll, 4 pitch, 5 yaw rate, rad/s) after `after_s`."""
    s = load_series(log, ["/plant/truth"])
    t = s.t_s("/plant/truth")
    return s.field("/plant/truth", "body_twist")[t > after_s, axis]


@pytest.mark.slow
def test_the_rolling_yaw_mode_stays_damped_on_a_heavy_stiff_envelope_point(tmp_path, capsys):
    # With only the two pose-holding legs damping yaw, bump 2 kicked this point's ~4 Hz rolling
    # yaw mode into a cycle that lasted to the end (yaw rate std 0.1-0.2 rad/s from 11 s, LF / LH
    # force RMS 13-18 %); every leg damping it: 0.002-0.012 rad/s (docs/tuning.md).
    m = _run(tmp_path, capsys, "y", "--seed", "1745253743", "--legs", "left",
             *_sets(HEAVY_STIFF), terrain=None, duration=14)
    assert m["final_mode"] == "ACTIVE"
    yaw_rate = _body_rate_after(m["log"], 11.5, 5)
    assert yaw_rate.std() < 0.03, yaw_rate.std()


@pytest.mark.slow
def test_the_soft_tyres_ramp_pitch_is_levelled_by_the_pose_holding_legs(tmp_path, capsys):
    # --legs left, tyre stiffness x0.5: the drive ramp's load transfer onto the right pair swung
    # the body's ~1.1 Hz pitch mode on those two tyres (worst 1 s pitch-rate window 0.023-0.027
    # rad/s); the pair's levelling damps it (measured ~0.011 over the ramp).
    argv = ["run", "speed-bumps", "--duration", "4", "--out", str(tmp_path / "p.mcap"),
            "--no-plot", "--json", "--legs", "left",
            "--set", "plant.contact.tire_stiffness_n_per_m=100000.0"]
    assert main(argv) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["final_mode"] == "ACTIVE"
    assert m["pitch_rate_worst_std_radps"] < 0.02, m["pitch_rate_worst_std_radps"]

# Joint envelope draws (sweeps/envelope.toml --seed 17): a heavy, sticky robot at 0.87 m/s, and
# stiff, lightly damped tyres with slow drives at 0.81 m/s.
HEAVY_FAST = {
    "plant.body.total_mass_kg": 283.4, "plant.body.com_forward_m": -0.0334,
    "plant.body.com_lateral_m": 0.0401, "plant.contact.tire_stiffness_n_per_m": 296100.0,
    "plant.contact.tire_damping_n_s_per_m": 1594.0,
    "plant.contact.lateral_stiffness_n_per_m": 76430.0,
    "plant.contact.longitudinal_stiffness_n_per_m": 114650.0,
    "plant.actuator.current_loop_tau_s": 0.001544, "plant.sensors.load_cell_bias_n": 11.14,
    "plant.sensors.load_cell_noise_n": 2.64, "plant.sensors.gyro_bias_radps": 0.01134,
    "plant.sensors.accel_bias_mps2": 0.1403, "plant.actuator.static_friction_coeff": 0.1885,
    "plant.actuator.dynamic_friction_coeff": 0.0943, "plant.actuator.friction_floor_n": 3.77,
    "scenario.speed_mps": 0.875,
}
STIFF_SLOW_DRIVES = {
    "plant.body.total_mass_kg": 241.4, "plant.body.com_forward_m": -0.0139,
    "plant.body.com_lateral_m": -0.0268, "plant.contact.tire_stiffness_n_per_m": 330500.0,
    "plant.contact.tire_damping_n_s_per_m": 917.2,
    "plant.contact.lateral_stiffness_n_per_m": 161800.0,
    "plant.contact.longitudinal_stiffness_n_per_m": 242600.0,
    "plant.actuator.current_loop_tau_s": 0.002596, "plant.sensors.load_cell_bias_n": 11.41,
    "plant.sensors.load_cell_noise_n": 2.50, "plant.sensors.gyro_bias_radps": 0.0081,
    "plant.sensors.accel_bias_mps2": 0.1619, "plant.actuator.static_friction_coeff": 0.1245,
    "plant.actuator.dynamic_friction_coeff": 0.0622, "plant.actuator.friction_floor_n": 2.49,
    "scenario.speed_mps": 0.814,
}


@pytest.mark.slow
def test_the_force_tracking_legs_follow_the_high_bump_at_speed(tmp_path, capsys):
    # Over bump 2 (11 cm) at 0.87 m/s an impedance offset rate clamp at 0.5 m/s cut the left
    # legs' retraction off: the hind-right wheel lifted, LF / LH force RMS 12.5 / 9.5 % over 24 s
    # (docs/tuning.md); the clamp now lies above the terrain's rate at the envelope's top speed.
    m = _run(tmp_path, capsys, "f", "--seed", "754710858", "--legs", "left", *_sets(HEAVY_FAST),
             terrain=None, duration=13)
    assert m["final_mode"] == "ACTIVE"
    assert m["LF_force_rms_pct"] < 8.0 and m["LH_force_rms_pct"] < 8.0, (
        m["LF_force_rms_pct"], m["LH_force_rms_pct"])


@pytest.mark.slow
def test_bump_2_does_not_kick_the_plates_collective_roll_mode_into_a_cycle(tmp_path, capsys):
    # Stiff, lightly damped tyres and drives 1.7x slower than the firmware believes: bump 2 kicked
    # the plates' collective roll mode into a 32 Hz cycle and the oscillation monitor braked the
    # struts (STANDBY) within 0.5 s; the MPC's plate roll- and pitch-rate weights damp it
    # (docs/tuning.md).
    m = _run(tmp_path, capsys, "r", "--seed", "2137937581", "--legs", "left",
             *_sets(STIFF_SLOW_DRIVES), terrain=None, duration=12.5)
    assert m["final_mode"] == "ACTIVE"
    roll_rate = _body_rate_after(m["log"], 10.5, 3)
    assert roll_rate.std() < 0.02, roll_rate.std()


def test_the_robots_strut_limit_is_its_cylinders_rating_and_the_bus_carries_it():
    """[drives.robot] is the plant's cylinder rating (not the rig's ±700 N, not a bus-imposed
    cut), and the DBC's force signals carry it: the command, and a pushing strut's load-cell
    reading with the drives' static friction on top."""
    from firmware.params import load_params
    from hal.codec import load_protocol
    from plant.params import load_robot
    from tools.assembly import check_force_limit

    params = load_params(hardware="robot")
    act = load_robot().actuator
    assert params.controllers.mpc.u_max_n == act.force_limit_n
    proto = load_protocol()
    check_force_limit(params, proto)  # raises if the DBC cannot carry it
    cell = proto.node_message(proto.cylinders[0], "TPDO").spec.signal("strut_force")
    reading = act.force_limit_n * (1.0 + act.static_friction_coeff) + act.friction_floor_n
    assert reading <= cell.maximum, (reading, cell.maximum)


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


# -- metrics on series where the answer is known ----------------------------------------------

PERIOD = 0.003


def _synthetic_series(ctx_extra: dict | None = None):
    """10 s of a robot rolling at 0.5 m/s from 1 s over a depression under the right wheels at
    x = 3.0..3.5 m, with a 38 Hz roll burst on level ground (2..3 s) and a bigger one while RF is
    in the depression (6..7 s, not on level ground), RF lifted off 6.0..6.5 and 6.8..7.0 s, LF
    tracking 600 N with a 30 N sine error, RF holding 500 +- 40 N, RF strut 0 at the force limit
    4.0..4.6 s, RF's plate 4 cm down while its wheel is in the depression."""
    from tools.logtools.series import LogSeries

    t = np.arange(0, round(10.0 / PERIOD)) * PERIOD
    dist = 0.5 * np.maximum(t - 1.0, 0.0)
    base = np.array([0.5, -0.5, 0.5, -0.5])
    items = []
    for k, tk in enumerate(t):
        wx = base + dist[k]
        roll_rate = 0.0
        if 2.0 <= tk < 3.0:
            roll_rate = 0.3 * np.sin(2 * np.pi * 38.0 * tk)
        elif 6.0 <= tk < 7.0:
            roll_rate = 1.0 * np.sin(2 * np.pi * 20.0 * tk)
        pitch_rate = 0.05 * np.sin(2 * np.pi * 5.0 * tk)
        normal = [600.0] * 4
        if 6.0 <= tk < 6.5 or 6.8 <= tk < 7.0:
            normal[2] = 0.0
        support = [600.0 + 30.0 * np.sin(2 * np.pi * 2.0 * tk), 600.0,
                   500.0 + (40.0 if np.sin(2 * np.pi * tk) >= 0 else -40.0), 600.0]
        z = [-0.9, -0.9, -0.94 if 3.0 <= wx[2] <= 3.5 else -0.9, -0.9]
        truth = {
            "body_pose": [0.0] * 6,
            "body_twist": [0.0, 0.0, 0.0, roll_rate, pitch_rate, 0.0],
            "body_accel_z": 0.0,
            "legs": [{"plate_pose": [0.0, 0.0, zi, 0.0, 0.0, 0.0]} for zi in z],
            "contact_normal_n": normal,
            "support_n": support,
            "wheel_x_m": list(wx),
            "distance_m": float(dist[k]),
        }
        tn = round(tk * 1e9)
        items.append(("/plant/truth", tn, truth))
        for i in range(4):
            cmd = [100.0] * 6
            if i == 2 and 4.0 <= tk < 4.6:
                cmd[0] = -700.0
            items.append((f"/fw/leg{i}/control", tn, {"command": cmd, "f_target": 600.0}))
    ctx = {
        "bumps": {"left": [], "right": []},
        "dips": {"left": [], "right": [[3.0, 3.5]]},
        "uneven": {"left": [], "right": [[2.87, 3.63]]},
        "tracking_legs": [0], "braked_legs": [],
        "enable_at_s": 0.3, "drive_start_s": 1.0, "force_limit_n": 700.0,
        "liftoff_below_n": 20.0, "saturation_within_n": 1.0, "oscillation_window_s": 1.0,
        **(ctx_extra or {}),
    }
    return LogSeries.from_messages(items), {"scenario_context": json.dumps(ctx)}


@pytest.fixture(scope="module")
def synthetic_metrics():
    from tools.scenarios.speed_bumps import SPEED_BUMPS

    return SPEED_BUMPS.metrics(*_synthetic_series())


def test_force_error_of_a_tracking_leg_is_against_its_target(synthetic_metrics):
    m = synthetic_metrics
    assert m["LF_force_target_n"] == pytest.approx(600.0)
    assert m["LF_force_rms_n"] == pytest.approx(30.0 / np.sqrt(2), rel=1e-3)
    assert m["LF_force_max_n"] == pytest.approx(30.0, rel=1e-3)
    assert m["LF_force_rms_pct"] == pytest.approx(100 * 30.0 / np.sqrt(2) / 600.0, rel=1e-3)
    assert "LF_force_mean_n" not in m


def test_force_error_of_a_pose_holding_leg_is_about_its_own_mean(synthetic_metrics):
    m = synthetic_metrics
    assert m["RF_force_mean_n"] == pytest.approx(500.0, abs=0.5)
    assert m["RF_force_rms_n"] == pytest.approx(40.0, abs=0.5)
    assert m["RF_force_max_pct"] == pytest.approx(8.0, abs=0.1)
    assert m["LH_force_rms_n"] == pytest.approx(0.0, abs=1e-9)  # a steady leg: no variation
    assert "RF_force_target_n" not in m


def test_oscillation_is_the_worst_level_ground_window_and_its_frequency(synthetic_metrics):
    m = synthetic_metrics
    # the 1.0 rad/s burst at 6..7 s is while RF is in the depression: not level ground
    assert m["roll_rate_worst_std_radps"] == pytest.approx(0.3 / np.sqrt(2), rel=0.01)
    assert m["roll_rate_worst_freq_hz"] == pytest.approx(38.0, abs=0.5)
    assert m["roll_rate_worst_from_s"] == pytest.approx(2.0, abs=0.01)
    assert m["pitch_rate_worst_std_radps"] == pytest.approx(0.05 / np.sqrt(2), rel=0.01)
    assert m["pitch_rate_worst_freq_hz"] == pytest.approx(5.0, abs=0.5)


def test_liftoff_time_per_wheel(synthetic_metrics):
    m = synthetic_metrics
    assert m["RF_liftoff_s"] == pytest.approx(0.7, abs=2 * PERIOD)
    assert m["RF_liftoff_longest_s"] == pytest.approx(0.5, abs=2 * PERIOD)
    for leg in ("LF", "LH", "RH"):
        assert m[f"{leg}_liftoff_s"] == 0.0


def test_saturation_time_per_leg(synthetic_metrics):
    m = synthetic_metrics
    assert m["RF_saturated_s"] == pytest.approx(0.6, abs=2 * PERIOD)
    assert m["LF_saturated_s"] == 0.0


def test_braked_legs_have_no_saturation_time():
    from tools.scenarios.speed_bumps import SPEED_BUMPS

    m = SPEED_BUMPS.metrics(*_synthetic_series({"braked_legs": [0, 1, 2, 3]}))
    assert not any(k.endswith("_saturated_s") for k in m)


def test_depressions_are_features_with_elongation_and_time(synthetic_metrics):
    m = synthetic_metrics
    assert m["RF_elongation_dip1_cm"] == pytest.approx(4.0, abs=1e-6)  # + = plate down
    assert m["RH_elongation_dip1_cm"] == pytest.approx(0.0, abs=1e-6)
    assert m["right_dip1_from_s"] == pytest.approx(6.0, abs=PERIOD)
    assert m["right_dip1_time_s"] == pytest.approx(3.0, abs=2 * PERIOD)
    assert not any("bump" in k for k in m)


def test_no_metric_is_nan_and_what_does_not_apply_is_absent(synthetic_metrics):
    m = synthetic_metrics
    assert all(np.isfinite(v) for v in m.values() if isinstance(v, float)), m
    assert not any(k.startswith("imu_") for k in m)  # the series has no /fw/imu


def test_features_of_the_terrain_fixtures():
    from plant.terrain import load_terrain
    from tools.scenarios.speed_bumps import check_terrain, features, uneven

    for name, sign, depth in (("pothole", -1, 0.05), ("kerb", +1, 0.06)):
        for sides, where in (("right", (1,)), ("both", (0, 1))):
            g = load_terrain(str(DATA / f"{name}_{sides}.csv"))
            check_terrain(g, 0.8, 0.4)  # within the tyres' friction slope and a stroke
            assert float(np.abs(g.z_m).max()) == pytest.approx(depth)
            for side in (0, 1):
                found = features(g, side, sign)
                assert len(found) == (1 if side in where else 0), (name, sides, side, found)
                assert features(g, side, -sign) == []
                # two slopes each: the pothole's edges (its bottom is level), the kerb's edge
                # and its far end (the profile's step back to z = 0 at 30 m)
                assert len(uneven(g, side, 0.127)) == (2 if side in where else 0)
    kerb = load_terrain(str(DATA / "kerb_right.csv"))
    # a kerb stays up: the feature runs from its edge to the end of the profile
    (x0, x1), = features(kerb, 1, +1)
    assert x0 < 1.6 and x1 == pytest.approx(30.0)


@pytest.mark.slow
def test_a_short_real_run_has_every_leg_metric_and_no_nan(tmp_path, capsys):
    m = _run(tmp_path, capsys, "short", terrain=DATA / "pothole_right.csv", duration=1.5)
    assert m["final_mode"] == "ACTIVE"
    for leg in ("LF", "LH", "RF", "RH"):
        for key in ("force_rms_n", "force_max_n", "force_rms_pct", "force_max_pct",
                    "liftoff_s", "liftoff_longest_s", "saturated_s"):
            assert f"{leg}_{key}" in m, (leg, key)
    # --legs left: LF, LH track their targets, RF, RH hold pose and report about their mean
    assert {"LF_force_target_n", "LH_force_target_n", "RF_force_mean_n",
            "RH_force_mean_n"} <= set(m)
    assert "RF_force_target_n" not in m
    for name in ("roll", "pitch"):
        assert 0.0 <= m[f"{name}_rate_worst_std_radps"] < 0.5
        assert m[f"{name}_rate_worst_freq_hz"] > 0.0
    assert m["LF_liftoff_s"] == 0.0  # standing and rolling on flat ground: every wheel down
    assert not any("dip" in k for k in m)  # the pothole is still ahead at 1.5 s
    assert all(np.isfinite(v) for v in m.values() if isinstance(v, float)), m
    assert main(["log", "report", m["log"], "--no-plot", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["disagreements"] == []


@pytest.mark.slow
def test_rigid_robot_brakes_every_strut_while_active(tmp_path, capsys):
    m = _run(tmp_path, capsys, "rigid", "--impedance", "rigid", duration=1.5)
    assert m["final_mode"] == "ACTIVE"
    s = load_series(m["log"], ["/plant/truth", "/fw/mode"])
    assert [x["mode"] for x in s.messages("/fw/mode")][-1] == "ACTIVE"
    t = s.t_s("/plant/truth")
    active = t > 0.35  # enable at 0.3 s, the first commands on the bus within a cycle
    # every drive in BRAKE while ACTIVE (off would put them in FORCE), the lengths held
    assert (s.field("/plant/truth", "legs.*.drive_modes")[active] == 0).all()
    lengths = s.field("/plant/truth", "legs.*.strut_lengths")[active]
    assert np.abs(lengths - lengths[0]).max() < 1e-3
    assert not any(k.endswith("_saturated_s") for k in m)  # braked: no command to saturate
    assert all(f"{leg}_force_mean_n" in m for leg in ("LF", "LH", "RF", "RH"))


# The cases not crossed yet (seed 1, 8 s, the robot's struts within their 2 kN rating; numbers in
# docs/scenarios.md, terrain cases): none. The braked robot, pushed by the PI wheel drives into the
# one-sided pothole's far edge, loads a braked strut with 3.3 kN, which the DBC's force signals
# carry since their 0.2 N quanta (+-6500 N).
NOT_ACROSS: dict[tuple[str, str], str] = {}


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["pothole_right", "pothole_both", "kerb_right", "kerb_both"])
@pytest.mark.parametrize("mode", ["adaptive", "constant", "off", "rigid"])
def test_terrain_cases_are_crossed_upright(tmp_path, capsys, terrain, mode):
    # seed 1, 8 s: the hind wheels are past each feature by ~6.3 s (docs/scenarios.md's table)
    argv = ["run", "speed-bumps", "--duration", "8", "--out", str(tmp_path / "t.mcap"),
            "--no-plot", "--json", "--terrain", str(DATA / f"{terrain}.csv"), "--impedance", mode]
    rc = main(argv)
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # upright in every case, whatever the supervisor did (no roll-over)
    for k in ("roll_min_deg", "roll_max_deg", "pitch_min_deg", "pitch_max_deg"):
        assert abs(m[k]) < 30.0, (k, m[k])
    if terrain.startswith("pothole"):
        across = "right_dip1_time_s" in m  # the hind wheel left the pothole
    else:
        s = load_series(m["log"], ["/plant/truth"])
        across = s.field("/plant/truth", "wheel_x_m")[-1, [1, 3]].min() > 1.65  # on the kerb
    crossed = rc == 0 and m["final_mode"] == "ACTIVE" and across
    if (mode, terrain) in NOT_ACROSS:  # strict: a case that now crosses must leave the list
        assert not crossed, f"{mode} on {terrain} now crosses: remove it from NOT_ACROSS"
        pytest.xfail(NOT_ACROSS[mode, terrain])
    assert crossed, (rc, m["final_mode"], across)


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["pothole_right", "kerb_right"])
def test_the_load_cells_carry_the_braked_robots_impacts_at_1_mps(tmp_path, capsys, terrain):
    """At 1.0 m/s a braked RF strut carries 4.0 / 4.8 kN at the one-sided pothole's far edge /
    at the kerb (docs/scenarios.md): the firmware reads it as a valid value within the DBC's
    strut_force range, and the braked robot crosses, still ACTIVE."""
    from hal.codec import load_protocol

    proto = load_protocol()
    cell = proto.node_message(proto.cylinders[0], "TPDO").spec.signal("strut_force")
    argv = ["run", "speed-bumps", "--duration", "8", "--out", str(tmp_path / "t.mcap"),
            "--no-plot", "--json", "--terrain", str(DATA / f"{terrain}.csv"),
            "--impedance", "rigid", "--speed", "1.0"]
    rc = main(argv)
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and m["final_mode"] == "ACTIVE", (rc, m["final_mode"])
    s = load_series(m["log"], ["/fw/leg2/estimate"])
    valid = s.field("/fw/leg2/estimate", "valid").astype(bool)
    peak = np.abs(s.field("/fw/leg2/estimate", "strut_forces")[valid]).max()
    assert 3500.0 < peak <= cell.maximum, (peak, cell.maximum)  # an impact, read as valid
