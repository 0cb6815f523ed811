"""`wheelleg log doctor`: passes a good log, fails schema, order and count problems."""

from __future__ import annotations

import json

from mcap.writer import Writer

from tools.cli import main
from tools.logtools.doctor import diagnose
from tools.logtools.schema import number, object_schema
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder


def _checks(path):
    return {name: ok for name, ok, _ in diagnose(path)["checks"]}


def test_good_log_passes_every_check(tmp_path, capsys):
    path = tmp_path / "good.mcap"
    with Recorder(path, metadata={}, flush_period_ns=10_000_000) as rec:
        n = record_cycles(rec, SyntheticRobot(seed=1), 40)
    res = diagnose(path)
    assert all(ok for _, ok, _ in res["checks"]), res["checks"]
    assert res["stats"]["messages"] == n and res["stats"]["chunks"] == 12
    assert main(["log", "doctor", str(path)]) == 0
    assert "FAIL" not in capsys.readouterr().out


def _raw_log(path, messages, schema):
    """A log written with the plain mcap Writer, so it can break the recorder's rules."""
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("s", "jsonschema", json.dumps(schema).encode())
        cid = w.register_channel("/x", "json", sid)
        for t, msg in messages:
            w.add_message(cid, t, json.dumps(msg).encode(), t)
        w.finish()


def test_schema_violation_and_time_reversal_fail(tmp_path, capsys):
    schema = object_schema({"x": number("m")})
    path = tmp_path / "bad.mcap"
    _raw_log(path, [(10, {"x": 1.0}), (20, {"x": "one"}), (15, {"x": 2.0})], schema)
    checks = _checks(path)
    assert checks["schemas"] is False and checks["time order"] is False
    assert checks["chunk CRCs"] and checks["message counts"]
    assert main(["log", "doctor", str(path)]) == 1
    out = capsys.readouterr().out
    assert "/x message 2: x: 'one' is not of type" in out
    assert "/x: 15 ns after 20 ns" in out
