"""filter, merge, topic patterns and multi-topic CSV on a real (short) whole-robot run."""

from __future__ import annotations

import csv
import io

import pytest

from tools.cli import main
from tools.errors import UsageError
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.cat import cat
from tools.logtools.filter import filter_log
from tools.logtools.merge import merge_logs
from tools.logtools.reader import open_log
from tools.logtools.topicsel import select

START = 1_767_225_600_000_000_000  # the default start time, 2026-01-01T00:00:00Z


@pytest.fixture(scope="module")
def bumps(tmp_path_factory):
    out = tmp_path_factory.mktemp("filter") / "sb.mcap"
    return run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.09, out=out)).log_path


TOPICS = ["/can/leg0", "/can/body", "/fw/leg0/control", "/fw/leg1/control", "/fw/leg0/estimate"]


@pytest.mark.parametrize(("inc", "exc", "want"), [
    (["/can/*"], [], ["/can/leg0", "/can/body"]),
    (["/fw/leg*/control"], [], ["/fw/leg0/control", "/fw/leg1/control"]),
    (["re:^/fw/leg0/"], ["*/estimate"], ["/fw/leg0/control", "/fw/leg0/estimate"]),
    (["re:^/fw/leg0/"], ["/fw/*/estimate"], ["/fw/leg0/control"]),
    (["/**"], ["/can/**"], ["/fw/leg0/control", "/fw/leg1/control", "/fw/leg0/estimate"]),
    (None, [], TOPICS),
])
def test_patterns_select_globs_and_regexes(inc, exc, want):
    assert select(TOPICS, inc, exc) == want


def test_a_pattern_matching_nothing_is_an_error():
    with pytest.raises(UsageError, match="no topic '/fw/legX'"):
        select(TOPICS, ["/fw/legX"])
    with pytest.raises(UsageError, match="bad regular expression"):
        select(TOPICS, ["re:("])


def _summary(path):
    with open_log(path) as log:
        counts = log.statistics.channel_message_counts
        return {c.topic: counts.get(c.id, 0) for c in log.channels.values()}, log.time_range()


def test_filter_keeps_the_topics_and_the_window(bumps, tmp_path):
    out = tmp_path / "f.mcap"
    n = filter_log(bumps, out, ["/fw/leg*/control", "/plant/truth"], ["/fw/leg3/*"],
                   "0.03", str(START + 60_000_000))
    counts, (t0, t1) = _summary(out)
    assert set(counts) == {"/fw/leg0/control", "/fw/leg1/control", "/fw/leg2/control",
                           "/plant/truth"}
    assert n == sum(counts.values()) > 0
    assert t0 >= START + 30_000_000 and t1 < START + 60_000_000
    with open_log(out) as log:
        assert log.run_metadata()["scenario"] == "speed-bumps"
        assert "wheelleg.dbc" in {a.name for a in log.attachments()}
    assert main(["log", "doctor", str(out)]) == 0
    # RFC 3339 bounds give the same window
    out2 = tmp_path / "f2.mcap"
    filter_log(bumps, out2, ["/plant/truth"], [], "2026-01-01T00:00:00.030Z",
               "2026-01-01T00:00:00.060Z")
    assert _summary(out2)[0]["/plant/truth"] == counts["/plant/truth"]


def test_filter_refuses_to_overwrite_and_leaves_nothing_on_error(bumps, tmp_path):
    out = tmp_path / "f.mcap"
    assert main(["log", "filter", str(bumps), "-o", str(out), "--include", "/nope"]) == 2
    assert not out.exists() and not list(tmp_path.iterdir())
    out.write_bytes(b"x")
    assert main(["log", "filter", str(bumps), "-o", str(out)]) == 2
    assert out.read_bytes() == b"x"


def test_merge_of_two_filtered_parts_is_the_union(bumps, tmp_path):
    a, b, m = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "m.mcap"
    filter_log(bumps, a, ["/can/*"])
    filter_log(bumps, b, None, ["/can/*"])
    n = merge_logs([a, b], m)
    counts, rng = _summary(m)
    orig, orig_rng = _summary(bumps)
    assert counts == orig and rng == orig_rng and n == sum(orig.values())
    with open_log(m) as log:
        times = [t for _, t, _, _ in log.messages()]
    assert times == sorted(times)
    assert main(["log", "merge", str(a), "-o", str(tmp_path / "one.mcap")]) == 2


def test_csv_of_several_topics_has_prefixed_columns(bumps):
    buf = io.StringIO()
    n = cat(bumps, ["/fw/leg*/control", "/plant/truth"], end_s=0.01, fmt="csv", out=buf)
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert n == len(rows) > 5
    assert {r["topic"] for r in rows} == {f"/fw/leg{i}/control" for i in range(4)} | {
        "/plant/truth"}
    truth = next(r for r in rows if r["topic"] == "/plant/truth")
    assert truth["/plant/truth.legs.2.plate_pose.2"] != ""
    assert truth["/fw/leg0/control.f_target"] == ""


def test_plot_expands_a_topic_glob(bumps, tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["log", "plot", str(bumps), "/fw/leg*/control.f_target", "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main(["log", "plot", str(bumps), "/nope*/x.y", "-o", str(out)]) == 2
