"""`wheelleg log compare`: identical runs are identical; a changed run names its first change."""

from __future__ import annotations

import json

from firmware.executive import NONDETERMINISTIC as EXECUTIVE_NONDETERMINISTIC
from tools.cli import main
from tools.logtools.compare import field_difference, first_difference
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder

META = {"scenario": "cmp", "seed": "2"}


class _Tamper:
    """Wraps a Recorder and changes one message (topic, cycle time) on its way in."""

    def __init__(self, rec, topic, t_ns, change):
        self.rec, self.topic, self.t_ns, self.change = rec, topic, t_ns, change

    def declare(self, *a, **k):
        self.rec.declare(*a, **k)

    def frame(self, *a):
        self.rec.frame(*a)

    def publish(self, topic, t_ns, msg):
        if topic == self.topic and t_ns == self.t_ns:
            msg = dict(msg)
            self.change(msg)
        self.rec.publish(topic, t_ns, msg)


def _log(path, noise_seed=0, tamper=None, cycles=30):
    with Recorder(path, metadata=META) as rec:
        sink = rec if tamper is None else _Tamper(rec, *tamper)
        record_cycles(sink, SyntheticRobot(seed=2, noise_seed=noise_seed), cycles)
    return str(path)


def test_identical_runs_compare_identical(tmp_path, capsys):
    a, b = _log(tmp_path / "a.mcap"), _log(tmp_path / "b.mcap")
    assert main(["log", "compare", a, b]) == 0
    out = capsys.readouterr().out
    assert "streams: identical" in out


def test_nondeterministic_fields_are_ignored(tmp_path, capsys):
    a = _log(tmp_path / "a.mcap", noise_seed=0)
    b = _log(tmp_path / "b.mcap", noise_seed=99)  # other solve/exec times only
    diff, n, ignored = first_difference(a, b)
    assert diff is None and n > 1000
    assert ignored["/fw/leg0/control"] == frozenset({"mpc_solve_time_s"})
    assert ignored["/fw/executive"] == frozenset(EXECUTIVE_NONDETERMINISTIC)
    assert main(["log", "compare", a, b, "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["identical"] is True


def test_first_difference_is_named_by_topic_time_and_field(tmp_path, capsys):
    a = _log(tmp_path / "a.mcap")
    t = 12 * 3_000_000

    def bump(msg):
        pose = list(msg["pose"])
        pose[2] += 1e-9
        msg["pose"] = pose

    b = _log(tmp_path / "b.mcap", tamper=("/fw/leg2/estimate", t, bump))
    diff, _, _ = first_difference(a, b)
    assert (diff.topic, diff.log_time_ns, diff.field) == ("/fw/leg2/estimate", t, "pose.2")
    assert diff.b - diff.a == 1e-9 or abs(diff.b - diff.a - 1e-9) < 1e-15
    assert main(["log", "compare", a, b]) == 1
    out = capsys.readouterr().out
    assert f"/fw/leg2/estimate at log_time {t} ns, field pose.2" in out


def test_a_change_in_a_nondeterministic_topic_field_only_is_ignored(tmp_path):
    a = _log(tmp_path / "a.mcap")
    b = _log(tmp_path / "b.mcap", tamper=("/fw/leg1/control", 9_000_000,
                                          lambda m: m.update(mpc_solve_time_s=1.0)))
    c = _log(tmp_path / "c.mcap", tamper=("/fw/leg1/control", 9_000_000,
                                          lambda m: m.update(mpc_iterations=99)))
    assert first_difference(a, b)[0] is None
    d = first_difference(a, c)[0]
    assert (d.topic, d.field, d.b) == ("/fw/leg1/control", "mpc_iterations", 99)


def test_a_shorter_run_differs_at_its_end(tmp_path):
    a = _log(tmp_path / "a.mcap", cycles=30)
    b = _log(tmp_path / "b.mcap", cycles=29)
    d = first_difference(a, b)[0]
    assert d.field == "<stream length>" and d.b == "<end of stream>"
    assert d.log_time_ns == 29 * 3_000_000


def test_field_difference_walks_nested_values():
    assert field_difference({"a": {"b": [1, 2, 3]}}, {"a": {"b": [1, 2, 4]}}) == ("a.b.2", 3, 4)
    assert field_difference({"a": [1, 2]}, {"a": [1, 2, 3]}) == ("a.length", 2, 3)
    assert field_difference({"a": 1}, {"a": 1.0}) == ("a", 1, 1.0)
    assert field_difference({"a": None}, {"a": None}) is None
