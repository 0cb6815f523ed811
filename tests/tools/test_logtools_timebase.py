"""Start times and log-time bounds in the forms users write them."""

from __future__ import annotations

import time

import pytest

from tools.cli import main
from tools.errors import UsageError
from tools.logtools.timebase import (
    default_start_ns,
    parse_log_time,
    parse_start_time,
    rfc3339_ns,
)

JAN1 = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def test_rfc3339_with_zone_offset_and_fraction():
    assert rfc3339_ns("2026-01-01T00:00:00Z") == JAN1 == default_start_ns()
    assert rfc3339_ns("2026-01-01T01:00:00+01:00") == JAN1
    assert rfc3339_ns("2026-01-01T00:00:00.25Z") == JAN1 + 250_000_000


def test_start_time_forms():
    assert parse_start_time(str(JAN1)) == JAN1
    assert parse_start_time("2026-01-01T00:00:00Z") == JAN1
    before = time.time_ns()
    assert before <= parse_start_time("now") <= time.time_ns()
    for bad in ("yesterday", "-5", "2026-13-01T00:00:00Z", ""):
        with pytest.raises(UsageError):
            parse_start_time(bad)


def test_log_time_bounds_seconds_ns_and_rfc3339():
    assert parse_log_time("1.5", JAN1, "--start") == JAN1 + 1_500_000_000
    assert parse_log_time(str(JAN1 + 7), JAN1, "--start") == JAN1 + 7
    assert parse_log_time("2026-01-01T00:00:02Z", 0, "--end") == JAN1 + 2_000_000_000
    for bad in ("inf", "nan", "-1", "1e400", "soon"):
        with pytest.raises(UsageError):
            parse_log_time(bad, JAN1, "--start")


def test_run_refuses_a_bad_start_time_before_running(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert main(["run", "leg-bezier", "--duration", "0.01", "--out", str(out),
                 "--start-time", "tomorrow"]) == 2
    assert "--start-time 'tomorrow'" in capsys.readouterr().err
    assert not out.exists()


def test_start_time_moves_log_time_not_the_messages(tmp_path):
    from tools.logtools.reader import open_log

    logs = []
    for name, start in (("a", None), ("b", "2030-06-01T12:00:00Z")):
        out = tmp_path / f"{name}.mcap"
        argv = ["run", "leg-bezier", "--duration", "0.03", "--out", str(out), "--no-plot"]
        assert main(argv + (["--start-time", start] if start else [])) == 0
        logs.append(out)
    with open_log(logs[0]) as a, open_log(logs[1]) as b:
        ta, tb = a.time_range()[0], b.time_range()[0]
        assert ta - JAN1 == tb - rfc3339_ns("2030-06-01T12:00:00Z") < 10_000_000
        ma = [m for _, _, m in a.decoded(["/plant/truth"])]
        mb = [m for _, _, m in b.decoded(["/plant/truth"])]
    assert [m["t_ns"] for m in ma] == [m["t_ns"] for m in mb]  # sim ns unchanged
