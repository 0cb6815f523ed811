"""tools/benchmarks/startup.py: a launch reports its first tick; a failed launch says so."""

from __future__ import annotations

import pytest

from tools.benchmarks.startup import first_tick_ns


@pytest.mark.slow
def test_a_launch_reports_its_first_tick_and_writes_its_log(tmp_path):
    out = tmp_path / "s.mcap"
    ns = first_tick_ns(out)
    assert 0 < ns < 300e9 and out.stat().st_size > 0


@pytest.mark.slow
def test_a_launch_that_fails_raises_with_the_runs_last_line(tmp_path):
    blocker = tmp_path / "a-file"  # the log's folder cannot be made where a file stands
    blocker.write_text("")
    with pytest.raises(RuntimeError, match=r"the run failed: .*cannot create folder"):
        first_tick_ns(blocker / "s.mcap")
