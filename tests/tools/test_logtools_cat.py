"""`wheelleg log cat`: ndjson copies messages verbatim; csv flattens one topic; time windows."""

from __future__ import annotations

import csv
import io
import json

import pytest

from tools.cli import main
from tools.logtools.cat import cat
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("cat") / "run.mcap"
    with Recorder(path, metadata={}) as rec:
        record_cycles(rec, SyntheticRobot(seed=8), 30)
    return path


def test_ndjson_window_and_topics(log, capsys):
    assert main(["log", "cat", str(log), "--topics", "/fw/imu", "/plant/truth",
                 "--start", "0.006", "--end", "0.015"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["topic"], r["log_time_ns"]) for r in rows] == [
        (t, k * 3_000_000) for k in (2, 3, 4) for t in ("/fw/imu", "/plant/truth")
    ]
    assert rows[0]["sequence"] == 2
    assert len(rows[1]["message"]["legs"]) == 4


def test_csv_flattens_arrays_and_nested_objects(log):
    buf = io.StringIO()
    n = cat(log, ["/fw/leg1/estimate"], fmt="csv", out=buf)
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert n == len(rows) == 30
    assert "strut_forces.5" in rows[0] and rows[5]["fk_status"] == "converged"
    buf = io.StringIO()
    cat(log, ["/plant/truth"], end_s=0.001, fmt="csv", out=buf)
    (row,) = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert float(row["legs.3.plate_pose.2"]) == pytest.approx(-0.976, abs=1e-3)
    assert row["log_time_ns"] == "0"


def test_bad_windows_are_refused(log, capsys):
    assert main(["log", "cat", str(log), "--start", "0.5", "--end", "0.1"]) == 2
    assert "--end must be after --start" in capsys.readouterr().err
    assert main(["log", "cat", str(log), "--start", "-1"]) == 2
    assert "seconds >= 0" in capsys.readouterr().err
