"""`wheelleg log report`: metrics recomputed from the log equal the same function run in memory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tools import metrics
from tools.cli import main
from tools.errors import LogFileError, UsageError
from tools.logtools.report import summary_message, summary_schema
from tools.logtools.series import LogSeries, load_series
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder

SCENARIO = "test_bump_report"
CYCLES = 60


def bump_metrics(series: LogSeries, meta: dict) -> dict:
    z = series.field("/plant/truth", "body_pose")[:, 2]
    f = series.field("/fw/leg0/estimate", "support_force")
    forces = series.field("/fw/leg1/estimate", "strut_forces")
    t = series.t_ns("/plant/truth")
    return {
        "seed": int(meta["seed"]),
        "z_max_m": float(z.max()),
        "z_min_at_s": float(t[int(np.argmin(z))] * 1e-9),
        "support_mean_n": float(f.mean()),
        "strut3_rms_n": float(np.sqrt(np.mean(forces[:, 3] ** 2))),
        "distance_m": float(series.field("/plant/truth", "distance_m")[-1]),
        "active_cycles": int(np.sum(series.field("/fw/leg0/control", "controller") == "mpc")),
    }


TOPICS = ["/plant/truth", "/fw/leg0/estimate", "/fw/leg1/estimate", "/fw/leg0/control"]


@pytest.fixture
def registered():
    metrics.register(SCENARIO, bump_metrics, topics=TOPICS,
                     key_signals=["/plant/truth.body_pose.2", "/fw/leg0/estimate.support_force"])
    yield
    metrics.unregister(SCENARIO)


def _in_memory(seed=4):
    robot = SyntheticRobot(seed=seed)
    items = []
    for k in range(CYCLES):
        robot.frames(k)  # keep the generator in step with the recorded run
        items += robot.messages(k)
    return LogSeries.from_messages(items, TOPICS)


def _record(path, summary=None, seed=4):
    with Recorder(path, metadata={"scenario": SCENARIO, "seed": str(seed)}) as rec:
        record_cycles(rec, SyntheticRobot(seed=seed), CYCLES)
        if summary is not None:
            msg = summary_message(summary)
            cid = rec.channel("/run/summary", summary_schema(msg))
            rec.write(cid, CYCLES * 3_000_000, msg)
    return path


def test_report_recomputes_the_registered_metrics(tmp_path, capsys, registered):
    expected = bump_metrics(_in_memory(), {"seed": "4"})
    log = _record(tmp_path / "run.mcap", summary=expected)
    assert main(["log", "report", str(log), "--json", "-o", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    res = json.loads(out.strip().splitlines()[-1])
    assert res["kind"] == "scenario" and res["scenario"] == SCENARIO
    assert res["metrics"] == expected
    assert res["disagreements"] == []
    assert "recorded /run/summary: agrees" in out
    png = tmp_path / "rep" / "run_report.png"
    assert res["png"] == str(png) and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_flags_a_recorded_summary_that_disagrees(tmp_path, capsys, registered):
    wrong = dict(bump_metrics(_in_memory(), {"seed": "4"}), z_max_m=0.0)
    log = _record(tmp_path / "run.mcap", summary=wrong)
    assert main(["log", "report", str(log), "--no-plot"]) == 0
    assert "differs in z_max_m" in capsys.readouterr().out


def test_unknown_scenario_gets_the_generic_report(tmp_path, capsys):
    log = _record(tmp_path / "run.mcap")  # SCENARIO not registered here
    assert main(["log", "report", str(log), "--json", "-o", str(tmp_path)]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["kind"] == "generic"
    m = res["metrics"]
    assert m["can_frames"] == 53 * CYCLES
    assert m["topics"]["/plant/truth"]["messages"] == CYCLES
    assert m["topics"]["/fw/leg0/estimate"]["rate_hz"] == pytest.approx(1 / 3e-3, rel=0.01)
    assert [mode for _, mode in m["mode_transitions"]] == ["BOOT", "STANDBY", "ACTIVE"]
    assert res["png"]  # /plant/truth exists: the generic key signals are plotted


def test_load_series_reads_only_the_requested_topics(tmp_path):
    log = _record(tmp_path / "run.mcap")
    s = load_series(log, ["/fw/imu"])
    assert s.topics == ["/fw/imu"]
    assert s.t_ns("/fw/imu").dtype == np.int64
    assert list(s.t_ns("/fw/imu")[:3]) == [0, 3_000_000, 6_000_000]
    assert s.field("/fw/imu", "gyro").shape == (CYCLES, 3)
    assert s.field("/fw/imu", "valid").dtype == bool
    with pytest.raises(LogFileError, match="not loaded"):
        s.t_ns("/plant/truth")
    with pytest.raises(LogFileError, match=r"no field 'gyr'.*gyro"):
        s.field("/fw/imu", "gyr")
    with pytest.raises(LogFileError, match="no topic '/nope'"):
        load_series(log, ["/nope"])


def test_series_nested_paths_and_nan(tmp_path):
    s = LogSeries.from_messages([
        ("/x", 1, {"v": np.array([1.0, np.nan]), "m": {"a": 3}}),
        ("/x", 2, {"v": np.array([2.0, 5.0]), "m": {"a": 4}}),
    ])
    v = s.field("/x", "v")
    assert v.shape == (2, 2) and np.isnan(v[0, 1]) and v[1, 1] == 5.0
    assert list(s.field("/x", "m.a")) == [3, 4]
    assert list(s.field("/x", "v.0")) == [1.0, 2.0]


def test_register_refuses_a_second_function_for_a_name(registered):
    with pytest.raises(UsageError, match="already has metrics"):
        metrics.register(SCENARIO, lambda s, m: {})
    metrics.register(SCENARIO, bump_metrics, topics=TOPICS)  # same function again: fine
