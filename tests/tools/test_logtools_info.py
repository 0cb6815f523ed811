"""`wheelleg log info`: duration, channel counts and rates, metadata, attachments — summary only."""

from __future__ import annotations

import json

from mcap.reader import make_reader

from firmware.executive import NONDETERMINISTIC as EXECUTIVE_NONDETERMINISTIC
from tools.cli import main
from tools.logtools.info import log_info
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder
from tools.run_metadata import run_metadata


def _wreck_chunks(path):
    """Overwrite the compressed bytes of every chunk: only a full scan would notice."""
    with path.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    for c in chunks:
        start = c.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(c.compression) + 8
        data[start : start + c.compressed_size] = bytes(c.compressed_size)
    path.write_bytes(bytes(data))


def test_info_reports_the_summary_without_reading_chunks(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    meta = run_metadata("speed_bump", 11, ["mpc.nc=4"], "sim")
    attach = [("robot.toml", b"x = 1\n", "text/x-toml")]
    with Recorder(path, metadata=meta, attachments=attach) as r:
        record_cycles(r, SyntheticRobot(seed=11), 101)  # t = 0 .. 300 ms
    _wreck_chunks(path)
    assert main(["log", "doctor", str(path)]) == 1  # the chunks really are unreadable now
    capsys.readouterr()
    info = log_info(path)
    assert info["duration_s"] == (300_000_000 + 13 * 110_000) * 1e-9
    ch = {c["topic"]: c for c in info["channels"]}
    assert ch["/can/leg2"]["messages"] == 13 * 101
    assert ch["/fw/imu"]["rate_hz"] == 100 / info["duration_s"]  # 101 messages, log span
    assert ch["/fw/executive"]["nondeterministic"] == sorted(EXECUTIVE_NONDETERMINISTIC)
    assert ch["/plant/truth"]["schema"] == "wheelleg.plant.truth"
    run = info["metadata"]["run"]
    assert run["scenario"] == "speed_bump" and run["seed"] == "11"
    assert json.loads(run["overrides"]) == ["mpc.nc=4"]
    assert "mcap" in json.loads(run["versions"])
    assert info["attachments"] == [{"name": "robot.toml", "media_type": "text/x-toml", "bytes": 6}]
    assert main(["log", "info", str(path), "--json"]) == 0
    out = capsys.readouterr().out
    assert "/can/leg2" in out and "speed_bump" in out and "robot.toml" in out
    assert json.loads(out.strip().splitlines()[-1])["messages"] == info["messages"]
