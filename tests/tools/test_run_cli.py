"""`wheelleg run`, `scenarios`, `params` end to end: real runs through the lockstep harness.

The log of a real run is checked with the tools the issue names: every message validates against
its channel's schema, `log report` recomputes the metrics the run printed, the candump export
decodes with cantools into the commands the firmware logged, `log compare` finds same-seed runs
identical and names the first difference between two seeds.
"""

from __future__ import annotations

import json

import cantools
import jsonschema
import pytest
from mcap.reader import make_reader

from hal.codec import load_protocol
from tools.cli import main
from tools.logtools.series import load_series

# 0.6 s with the fit from 0.05 s: one whole 2 Hz period after settling (a shorter one has no fit,
# and then no amplitude_error at all)
RUN = ["run", "leg-attitude", "--duration", "0.6", "--no-plot", "--set", "scenario.settle_s=0.05"]


def _json_tail(capsys) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    a, b, c = d / "a.mcap", d / "b.mcap", d / "c.mcap"
    for path, seed in ((a, 1), (b, 1), (c, 2)):
        assert main([*RUN, "--seed", str(seed), "--out", str(path)]) == 0
    return a, b, c


def test_scenarios_lists_every_scenario(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("leg-step", "leg-sine", "leg-attitude", "leg-bezier", "speed-bumps"):
        assert name in out


def test_params_lists_keys_with_units(capsys):
    assert main(["params", "--json"]) == 0
    p = _json_tail(capsys)
    assert p["plate.mass_kg"] == {"value": 6.422, "unit": "kg"}
    assert p["mpc.np"]["value"] == 5


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["run", "nope"], "unknown scenario 'nope'"),
        (["run", "leg-attitude", "--set", "mpc.bogus=1"], "unknown key 'mpc.bogus'"),
        (["run", "leg-attitude", "--set", "plant.body.total_mass_kg=-1"], "must be positive"),
        (["run", "leg-attitude", "--set", "scenario.frequency_hz=0"], "frequency_hz"),
        (["run", "leg-attitude", "--set", "mpc.np"], "expected KEY=VALUE"),
        (["run", "leg-attitude", "--duration", "-1"], "--duration must be positive"),
        (["run", "speed-bumps", "--terrain", "/nonexistent/terrain.csv"], "terrain.csv"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, fragment, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and fragment in err, err
    assert not (tmp_path / "x.mcap").exists()  # nothing half-written


def test_run_json_has_every_required_figure(tmp_path, capsys):
    assert main([*RUN, "--out", str(tmp_path / "r.mcap"), "--json"]) == 0
    m = _json_tail(capsys)
    for key in (
        "amplitude_error",
        "delay_s",
        "mpc_solve_time_p50_us",
        "mpc_solve_time_p99_us",
        "qp_status_counts",
        "overruns",
        "cycle_overruns",
        "real_time_factor",
    ):
        assert key in m, key
    assert m["final_mode"] == "ACTIVE"
    assert m["qp_status_counts"].get("solved", 0) > 150


def test_every_message_validates_against_its_schema(two_runs):
    with open(two_runs[0], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        validators = {
            cid: jsonschema.Draft202012Validator(json.loads(summary.schemas[ch.schema_id].data))
            for cid, ch in summary.channels.items()
            if ch.message_encoding == "json"  # the others: Foxglove's protobuf schemas
        }
        n = 0
        for _, channel, message in reader.iter_messages():
            if channel.id in validators:
                validators[channel.id].validate(json.loads(message.data))
            n += 1
    assert n > 1000
    topics = {ch.topic for ch in summary.channels.values()}
    assert {
        "/can/leg0",
        "/fw/leg0/control",
        "/fw/leg0/estimate",
        "/plant/truth",
        "/fw/mode",
        "/fw/executive",
        "/fw/hal",
        "/run/summary",
    } <= topics


def test_report_recomputes_what_the_run_recorded(two_runs, capsys):
    assert main(["log", "report", str(two_runs[0]), "--no-plot", "--json"]) == 0
    rep = _json_tail(capsys)
    assert rep["scenario"] == "leg-attitude" and rep["kind"] == "scenario"
    assert rep["disagreements"] == []
    assert rep["metrics"]["amplitude_error"] == rep["recorded_summary"]["amplitude_error"]


def test_same_seed_is_identical_and_other_seed_is_named(two_runs, capsys):
    a, b, c = two_runs
    main(["log", "compare", str(a), str(b)])
    assert "streams: identical" in capsys.readouterr().out
    main(["log", "compare", str(a), str(c)])
    out = capsys.readouterr().out
    # the seed changes the sensor noise: the first message to differ carries a sensor value
    assert "first difference" in out
    assert "/fw/leg0/estimate" in out or "/can/leg0" in out, out


def test_candump_decodes_into_the_commands_the_firmware_logged(two_runs, tmp_path, capsys):
    dump = tmp_path / "run.log"
    dbc = tmp_path / "wheelleg.dbc"
    assert main(["dbc", "-o", str(dbc)]) == 0
    assert main(["log", "candump", str(two_runs[0]), "-o", str(dump)]) == 0
    db = cantools.database.load_file(str(dbc))
    proto = load_protocol()
    rpdo1 = proto.node_message(proto.cylinders[0], "RPDO").frame_id
    decoded = []
    for line in dump.read_text().splitlines():
        _ts, _bus, frame = line.split()
        fid, data = frame.split("#")
        if int(fid, 16) == rpdo1:
            msg = db.decode_message(int(fid, 16), bytes.fromhex(data), decode_choices=False)
            decoded.append((msg["drive_mode"], msg["force_cmd"]))
    s = load_series(two_runs[0], ["/fw/leg0/control", "/fw/mode"])
    logged = s.field("/fw/leg0/control", "command")[:, 0]
    forces = [f for mode, f in decoded if mode == 1]
    assert decoded and {m for m, _ in decoded} == {0, 1}, {m for m, _ in decoded}
    assert len(forces) > 100
    # every force-mode command on the wire is one the firmware logged, to the DBC's quantum
    quantum = proto.node_message(proto.cylinders[0], "RPDO").spec.signal("force_cmd").scale
    tail = logged[-len(forces) :]
    assert max(abs(f - g) for f, g in zip(forces, tail, strict=True)) <= quantum / 2 + 1e-9


@pytest.mark.slow
def test_a_real_run_killed_with_sigkill_is_recovered(tmp_path, capsys):
    """The synthetic version (tests/tools/test_logtools_recover.py) pins "at most one flush period
    lost" exactly; this one checks the same tools on a real run's file."""
    import signal
    import subprocess
    import sys
    import time

    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "run", "leg-attitude", "--duration", "30",
         "--no-plot", "--out", str(log)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 400_000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert log.stat().st_size >= 400_000, "the run did not get far enough to test recovery"
    assert main(["log", "info", str(log)]) == 2  # no summary: refused with one line
    capsys.readouterr()
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(log), "-o", str(fixed)]) == 0
    assert main(["log", "doctor", str(fixed)]) == 0
    s = load_series(fixed, ["/plant/truth", "/fw/leg0/control"])
    t = s.t_ns("/plant/truth")
    assert t.size > 300 and (abs(s.t_ns("/fw/leg0/control")[-1] - t[-1]) <= 1_000_000_000)


def test_a_run_that_ends_in_safe_exits_1_with_mode_and_reason(tmp_path, capsys):
    # a cylinder that stops talking mid-run: the firmware's node timeout -> FAULT -> BRAKE -> SAFE
    log = tmp_path / "silent.mcap"
    rc = main([*RUN, "--duration", "0.8", "--out", str(log), "--json",
               "--fault", "silent:leg0.3@0.5s"])
    cap = capsys.readouterr()
    assert rc == 1
    m = json.loads(cap.out.strip().splitlines()[-1])
    assert m["final_mode"] == "SAFE"
    assert log.exists()  # the log and metrics are written all the same
    last = cap.err.strip().splitlines()[-1]
    # the reason is the cause (the FAULT transition's), not the confirming SAFE's
    assert last == "wheelleg run: firmware ended in SAFE: node timeout: leg0 node 3", last


def test_terminal_reason_is_the_first_fault_or_safe_transition():
    from firmware.modes import Mode, Transition
    from tools.lockstep_runner import terminal_reason

    seq = [Transition(1, Mode.STANDBY, Mode.ACTIVE, "enable"),
           Transition(2, Mode.ACTIVE, Mode.FAULT, "tilt"),
           Transition(3, Mode.FAULT, Mode.SAFE, "safe state confirmed")]
    assert terminal_reason(seq) == "tilt"
    assert terminal_reason(seq[:1]) == ""
    degraded = [seq[0], Transition(2, Mode.ACTIVE, Mode.STANDBY, "oscillation; struts braked")]
    assert terminal_reason(degraded) == "oscillation; struts braked"


def test_saturated_time_counts_samples_at_either_limit():
    import numpy as np

    from tools.scenarios.signal_metrics import saturated_time

    t = np.arange(1000) * 0.001
    cmd = np.zeros((1000, 6))
    cmd[100:200, 2] = 699.5   # within 1 N of +700
    cmd[300:350, 5] = -700.0  # at -700
    cmd[500:600, 0] = 690.0   # close, but not saturated
    assert saturated_time(t, cmd, 700.0, 1.0) == pytest.approx(0.150)


def test_a_raw_step_saturates_the_struts(tmp_path, capsys):
    # the unshaped 0.15 m step asks more than +-700 N gives: the struts sit at the limit
    assert main(["run", "leg-step", "--duration", "0.3", "--no-plot", "--json",
                 "--set", "scenario.shaped=false", "--out", str(tmp_path / "s.mcap")]) == 0
    m = _json_tail(capsys)
    assert 0.01 < m["saturated_s"] < 0.3, m["saturated_s"]


def test_signal_metrics_leave_out_what_a_response_does_not_show():
    import math

    import numpy as np

    from tools.scenarios.signal_metrics import sine_metrics, step_metrics, tracking_error

    t = np.arange(0.0, 1.0, 0.001)
    short = step_metrics(t, 0.5 * (t >= 0.1), 0.1, 1.0)  # stalls at half the step
    assert "rise_time_s" not in short
    assert short["steady_state_error_pct"] == pytest.approx(-50.0)
    full = step_metrics(t, 1.0 * (t >= 0.1), 0.1, 1.0)
    assert full["rise_time_s"] == pytest.approx(0.0)
    assert step_metrics(t, t, 2.0, 1.0) == {}  # no sample after the step
    assert sine_metrics(t, t, t, 0.5, 0.0) == {}  # not one whole period of 2 s
    assert tracking_error(np.zeros((0, 3)), np.zeros((0, 3))) == {}
    for out in (short, full):
        assert all(math.isfinite(v) for v in out.values())
